# Named object sets for `synteleop experiment --object-set NAME` (synteleop/object_sets.py):
# the objects beyond the five on which the README checks that the operator model generalises.
# A set is its `specs`, then `draw.count` primitives drawn with numpy default_rng(draw.seed)
# (the module docstring gives the ranges). `python -m synteleop.object_sets` prints them all.
# Every spec is our own choice or draw; no third-party data.
sets:
  A:
    about: >
      The eighth session's twelve (2026-12-24), chosen by hand and run before the map's
      ceilings were tried; the placement rules of the ninth and tenth sessions were developed on them.
    specs:
      - ycb:004_sugar_box
      - ycb:003_cracker_box
      - cylinder:r=0.03,h=0.12,mu=0.8,mass=0.1
      - cylinder:r=0.035,h=0.07,mu=0.4,mass=0.15
      - sphere:r=0.05,mu=0.5,mass=0.15
      - sphere:r=0.04,mu=0.4,mass=0.1
      - box:x=0.06,y=0.06,z=0.06,mu=0.4,mass=0.12
      - box:x=0.05,y=0.08,z=0.05,mu=0.6,mass=0.1
      - box:x=0.07,y=0.05,z=0.08,mu=0.3,mass=0.15
      - cylinder:r=0.025,h=0.1,mu=0.6,mass=0.08
      - box:x=0.04,y=0.04,z=0.06,mu=0.6,mass=0.05
      - sphere:r=0.035,mu=0.6,mass=0.06
  B:
    about: >
      Drawn in the ninth session before its placement rules (the floor, the turn) were changed,
      but those rules were run on it before they were kept: not a clean test. The YCB mustard
      bottle lies in its model orientation.
    specs:
      - ycb:006_mustard_bottle
    draw: {seed: 35, count: 11}
  C:
    about: >
      Drawn in the ninth session after its two placement rules were fixed (the clean test of
      them). Its YCB object was chosen by hand: every YCB model had been run before.
    specs:
      - ycb:010_potted_meat_can,mu=0.5
    draw: {seed: 36, count: 11}
  D:
    about: >
      Drawn in the tenth session after the near-face rule for boxes was fixed (its clean test);
      no sphere larger than the preset. Its three slender cylinders were in the eleventh
      session's grasp_s screen, so it is no longer a clean test of grasp_s.
    draw:
      seed: 37
      count: 11
      sphere_r: [0.025, 0.04]
      ycb_models: [003_cracker_box, 004_sugar_box, 005_tomato_soup_can, 006_mustard_bottle,
                   009_gelatin_box, 010_potted_meat_can]
  E:
    about: >
      Spheres larger than the preset, drawn in the tenth session after the near-point rule for
      spheres was fixed (its clean test).
    draw: {seed: 38, count: 8, shapes: [sphere], sphere_r: [0.0405, 0.05]}
  F:
    about: >
      Drawn in the eleventh session as set D was, after the grasp_s screen: a clean test of
      grasp_s 0.4.
    draw:
      seed: 41
      count: 11
      sphere_r: [0.025, 0.04]
      ycb_models: [003_cracker_box, 004_sugar_box, 005_tomato_soup_can, 006_mustard_bottle,
                   009_gelatin_box, 010_potted_meat_can]
  G:
    about: >
      Drawn in the twelfth session (2026-12-24), after the last change to the operator and the
      placement rules, with the widest ranges (spheres r 25-50 mm) and a YCB model drawn from
      all six: the clean test of the defaults as they stand. Committed before it was run.
    draw:
      seed: 43
      count: 11
      ycb_models: [003_cracker_box, 004_sugar_box, 005_tomato_soup_can, 006_mustard_bottle,
                   009_gelatin_box, 010_potted_meat_can]
