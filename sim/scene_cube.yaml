# The demo's scene (`synteleop demo`): sim/scene.yaml with one 55 mm, 0.1 kg cube
# (mu 0.8) on the table under the arm, and the arm where the demo's scripted
# trajectory starts (0.6 m above the cube, palm down; ScriptedTrajectory at t = 0,
# tests/test_scenes.py checks it). Keys not given here are those of the base.
base: scene.yaml
objects:
  - name: cube
    shape: cube
    size: 0.055           # edge [m]
    mass: 0.1             # [kg]
    mu: 0.8
    xyz: [0.55, 0.0, 0.0] # [m]; z from the table top (z_on_table)
    z_on_table: true
initial_arm:              # [rad]
  iiwa_joint_1: 0.56
  iiwa_joint_2: 0.4714
  iiwa_joint_3: -0.9851
  iiwa_joint_4: -1.0137
  iiwa_joint_5: 0.4029
  iiwa_joint_6: 1.8217
  iiwa_joint_7: 2.8801
