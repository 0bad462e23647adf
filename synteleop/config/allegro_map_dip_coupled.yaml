# A variant of the published map (allegro_map.yaml; same rule format, same rows) in which each
# Allegro finger's distal joint follows the human PIP through the DIP ~ 2/3 PIP coupling of the
# human finger (as used in hand modelling, e.g. Rijpkema & Girard 1991, "Computer animation of
# knowledge-based human grasping", SIGGRAPH) instead of the measured DIP. Why: the West & Hogan
# glove's DIP angles stay small (median 0.13-0.35 rad at the end of a grasp while the PIPs reach
# 0.95-1.35 rad), and the Allegro needs flexed distal links to hook an object under the palm. Used by
# `synteleop experiment --map synteleop/config/allegro_map_dip_coupled.yaml` (README, experiment).
joints:
  joint_0:  {source: null, gain: 0.0, offset: 0.3141592653589793}       # index ABD = pi/10
  joint_1:  {source: index_mcp, gain: 1.0, offset: 0.0}
  joint_2:  {source: index_pip, gain: 1.0, offset: 0.0}
  joint_3:  {source: index_pip, gain: 0.67, offset: 0.0}                # index DIP = 2/3 index PIP (COUPLED)
  joint_4:  {source: null, gain: 0.0, offset: 0.0}                      # middle ABD: FILLED, constant 0
  joint_5:  {source: middle_mcp, gain: 1.0, offset: 0.0}
  joint_6:  {source: middle_pip, gain: 1.0, offset: 0.0}
  joint_7:  {source: middle_pip, gain: 0.67, offset: 0.0}               # middle DIP = 2/3 middle PIP (COUPLED)
  joint_8:  {source: null, gain: 0.0, offset: -0.3141592653589793}      # ring ABD = -pi/10
  joint_9:  {source: ring_mcp, gain: 1.0, offset: 0.0}
  joint_10: {source: ring_pip, gain: 1.0, offset: 0.0}
  joint_11: {source: ring_pip, gain: 0.67, offset: 0.0}                 # ring DIP = 2/3 ring PIP (COUPLED)
  joint_12: {source: thumb_cmc_abduction, gain: 2.4, offset: -0.35, floor: 0.0}   # thumb rotation, SIGN
  joint_13: {source: thumb_cmc_rotation, gain: 1.0, offset: 0.0}        # thumb ABD: FILLED
  joint_14: {source: thumb_mcp, gain: 2.4, offset: 0.0, floor: 0.0}     # thumb MCP
  joint_15: {source: thumb_ip, gain: 1.0, offset: 0.0}                  # thumb IP
