# Default scene of the Drake simulation (loaded strictly by sim/config.py:
# unknown keys are errors; see the dataclasses there for every field's unit).
# Lengths m, angles deg (rpy_deg) or rad (joint positions), gains N m/rad and
# N m s/rad, times s.
drake_models: ""          # "" -> SYNTELEOP_DRAKE_MODELS
plant:
  time_step: 0.001
  discrete_contact_approximation: sap
  contact_model: point
  gravity_z: -9.81
mount:                    # X_L7H: palm on an L-bracket, palm normal = flange axis
  xyz: [-0.07, 0.0, 0.08]
  rpy_deg: [0.0, -90.0, 180.0]
table:
  top_center: [0.6, 0.0, 0.0]
  size: [0.8, 1.0, 0.1]
  mu: 0.8
objects:
  - name: sphere
    shape: sphere
    size: 0.04            # radius
    mass: 0.1
    mu: 0.8
    xyz: [0.55, 0.0, 0.0]
    z_on_table: true
controller:
  type: pd
  arm_kp: 4000.0
  arm_kd: 400.0
  finger_kp: 3.0
  finger_kd: 0.1
  gains: {}
  id_kp: 20.0
  id_kd: 5.0
  id_ki: 1.0
lcm:
  iiwa_status_period: 0.005
  allegro_status_period: 0.003
  iiwa_command_period: 0.005
  allegro_command_period: 0.003
  object_state_period: 0.01
  contact_summary_period: 0.01
  watchdog_timeout: 0.5
initial_arm:
  iiwa_joint_2: 0.6
  iiwa_joint_4: -1.6
  iiwa_joint_6: 0.9
initial_hand:
  joint_12: 0.263
hand_mu: -1.0             # < 0: as modelled (Drake's default 1.0)
filter_collisions: true
