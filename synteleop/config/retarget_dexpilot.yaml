# DexPilot-style retargeter (synteleop/vector_retarget.py, TELEOP_MODE=dexpilot):
# wrist -> fingertip and tip -> tip vectors, plus a pinch term that pulls the
# thumb and finger tips together when the human's are closer than pinch_off_m.
# Cost terms in m^2; see the module docstring. Unknown keys are errors.
method: dexpilot
scaling: 1.6
tip_weight: 1.0
intermediate_weight: 0.0
pair_weight: 0.2
huber_delta_m: 0.0        # Huber threshold [m] on each vector error, 0 = least squares
pinch_weight: 2.0
pinch_on_m: 0.03          # dex-retargeting's project_dist
pinch_off_m: 0.05         # dex-retargeting's escape_dist
collision_margin_m: 0.0005   # on top of spheres that already cover the boxes
collision_weight: 100.0
smooth_weight: 1.0e-4     # m^2/rad^2
damping: 1.0e-5           # m^2/rad^2 (Levenberg-Marquardt; plus smooth_weight)
max_iterations: 7         # per frame (bounds the p99); stops earlier once the largest step is below step_tolerance_rad
first_iterations: 30
step_tolerance_rad: 0.003
max_step_rad: 0.5
newton: true              # full Newton on the vector terms (else Gauss-Newton)
gradient_tolerance: 1.0e-4  # m^2/rad: stop once half the gradient of E is below this
decrease_tolerance: 1.0e-7  # m^2: stop once the next step would lower E by less than this
synergies: 0
basis_file: ""
