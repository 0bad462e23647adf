# Vector retargeter (synteleop/vector_retarget.py, TELEOP_MODE=vector): Allegro
# joint angles whose wrist -> fingertip vectors match the human's, scaled.
# Cost terms in m^2; see the module docstring. Unknown keys are errors.
method: vector
scaling: 1.6              # dex-retargeting's Allegro configs use 1.6
tip_weight: 1.0
intermediate_weight: 0.0
pair_weight: 0.0
huber_delta_m: 0.0        # Huber threshold [m] on each vector error, 0 = least squares
pinch_weight: 0.0
pinch_on_m: 0.03
pinch_off_m: 0.05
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
