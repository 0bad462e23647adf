# Paired canonical postures for the calibrated map (synteleop.map_calibration;
# regenerate the map with `synteleop calibrate-map`). Angles in radians; joints
# left out are 0. human_prototype: the grasp as an anatomical posture, used only
# to find the recorded (West & Hogan) final postures that make it; the map is
# fitted to those recorded postures. allegro: the same grasp made by the
# Allegro (joint_0..3 index abd/mcp/pip/dip, 4..7 middle, 8..11 ring, 12 thumb
# rotation into opposition, 13 thumb abduction, 14 thumb mcp, 15 thumb ip).
# The power posture is the scripted top grasp's as it settles in contact (its
# thumb rotation reaches 0.6-0.8 rad, not the commanded 0.92), which lifts all
# five test objects (README); the others are designed the same way: fingertips meeting
# the thumb tip (pinch, tripod), the thumb pad against a curled index (lateral).
nearest: 10
min_closing_share: 0.85   # glove thumb IP closes in 31 % of the recorded movements, thumb MCP in 74 %
grasps:
  open:
    allegro: {joint_12: 0.263}
  power:
    human_prototype: {thumb_cmc_rotation: -0.1, thumb_cmc_abduction: 0.75, thumb_mcp: 0.45, thumb_ip: 0.4,
                      index_mcp: 0.95, index_pip: 1.05, index_dip: 0.6, middle_mcp: 0.95, middle_pip: 1.05,
                      middle_dip: 0.6, ring_mcp: 0.95, ring_pip: 1.05, ring_dip: 0.6, little_mcp: 0.95,
                      little_pip: 1.05, little_dip: 0.6}
    allegro: {joint_1: 1.27, joint_2: 1.33, joint_3: 1.19, joint_5: 1.27, joint_6: 1.33, joint_7: 1.19,
              joint_9: 1.27, joint_10: 1.33, joint_11: 1.19, joint_12: 0.7, joint_13: 1.16, joint_14: 0.9,
              joint_15: 1.7}
  pinch:
    human_prototype: {thumb_cmc_rotation: -0.05, thumb_cmc_abduction: 0.8, thumb_mcp: 0.35, thumb_ip: 0.35,
                      index_mcp: 0.75, index_pip: 0.75, index_dip: 0.35, middle_mcp: 0.3, middle_pip: 0.4,
                      ring_mcp: 0.25, ring_pip: 0.35, little_mcp: 0.2, little_pip: 0.3}
    allegro: {joint_1: 0.9, joint_2: 0.8, joint_3: 0.6, joint_5: 0.5, joint_6: 0.5, joint_7: 0.3,
              joint_9: 0.4, joint_10: 0.4, joint_11: 0.3, joint_12: 0.9, joint_13: 0.9, joint_14: 0.6,
              joint_15: 0.7}
  tripod:
    human_prototype: {thumb_cmc_rotation: -0.05, thumb_cmc_abduction: 0.8, thumb_mcp: 0.35, thumb_ip: 0.35,
                      index_mcp: 0.75, index_pip: 0.75, index_dip: 0.35, middle_mcp: 0.75, middle_pip: 0.75,
                      middle_dip: 0.35, ring_mcp: 0.3, ring_pip: 0.4, little_mcp: 0.25, little_pip: 0.35}
    allegro: {joint_1: 0.9, joint_2: 0.8, joint_3: 0.6, joint_5: 0.9, joint_6: 0.8, joint_7: 0.6,
              joint_9: 0.5, joint_10: 0.5, joint_11: 0.3, joint_12: 0.9, joint_13: 0.9, joint_14: 0.7,
              joint_15: 0.7}
  lateral:
    human_prototype: {thumb_cmc_rotation: -0.4, thumb_cmc_abduction: 0.2, thumb_mcp: 0.3, thumb_ip: 0.3,
                      index_mcp: 1.2, index_pip: 1.3, index_dip: 0.6, middle_mcp: 1.2, middle_pip: 1.3,
                      middle_dip: 0.6, ring_mcp: 1.2, ring_pip: 1.3, ring_dip: 0.6, little_mcp: 1.2,
                      little_pip: 1.3, little_dip: 0.6}
    allegro: {joint_1: 1.4, joint_2: 1.5, joint_3: 1.1, joint_5: 1.4, joint_6: 1.5, joint_7: 1.1,
              joint_9: 1.4, joint_10: 1.5, joint_11: 1.1, joint_12: 0.4, joint_13: 0.3, joint_14: 0.7,
              joint_15: 0.5}
# The sequenced map (`--map sequenced`, synteleop.map_calibration.sequenced_thumb): the calibrated
# fingers, and a thumb that, as the human CMC abduction closes from its open value to its median
# grasp value (both from the recorded movements), first tucks under the palm and then turns into
# opposition. The two postures are the scripted top grasp's thumb_tuck and top_thumb through the
# published map (synthetic_hand.POSTURES), except joint_12 in the tuck, held at its open value
# (the published map gives it 0.30 there) so that each joint moves in one stage only.
sequenced_thumb:
  source: thumb_cmc_abduction
  tuck: {joint_12: 0.263, joint_13: 1.16, joint_14: 0.96, joint_15: 1.7}
  opposed: {joint_12: 0.92, joint_13: 1.16, joint_14: 0.96, joint_15: 1.7}
# The coupled map (`--map coupled`): the sequenced map whose thumb reads thumb_cmc_abduction as this many
# synergies of the packaged basis rebuild it from all 20 angles (README, "The coupled map").
coupled_synergies: 2
