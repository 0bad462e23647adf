# The default scene at a 2 ms plant step (sim/README.md "At a 2 ms step").
base: scene.yaml
plant: {time_step: 0.002}
