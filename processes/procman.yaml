# Processes of synergy-teleop, started by `synteleop up` (see tools/procman.py
# for the schema). They talk over LCM only, so each one can be restarted alone.
# Shipped in the package (synteleop/processes/procman.yaml), so an installed
# `synteleop up` finds it; a ./procman.yaml in the working directory wins.
#
#   synteleop up                      # default: the teleop group (camera + sliders)
#   synteleop up core                 # simulation + retargeting only
#   synteleop up --script demo --headless --set SIM_CONFIG=sim/scene_cube.yaml   # in a checkout: `synteleop demo`
#   synteleop up --dry-run teleop     # print the argv of every command
#   synteleop up --set CAMERA=1 --set LOG_FILE=out/logs/trial3.lcmlog
#
# ${PYTHON} is the interpreter running `synteleop up` and ${BIN_DIR} its
# directory (the venv's bin/), so nothing needs an activated venv or PATH.
# `${PYTHON} -m synteleop.cli NAME` is the `synteleop NAME` console script.
# Every command runs in the directory `synteleop up` was started in (cwd), so
# relative paths (out/logs, a --set LOG_FILE) are relative to it; the package's
# own files are named from ${CONFIG_DIR}, this file's directory.

cwd: ${WORK_DIR}

variables:
  LCM_URL: "udpm://239.255.76.67:7667?ttl=0"  # ttl=0: never leaves this machine
  CAMERA: 0  # OpenCV camera index or a video file
  # The camera's intrinsics YAML (synteleop calibrate-camera) for the wrist pose on HAND_POSE; "" = a default
  # from the image size (README, "Wrist pose from one camera").
  CAMERA_INTRINSICS: ""
  SIM_CONFIG: ${CONFIG_DIR}/../sim/scene.yaml
  LOG_DIR: out/logs
  # lcm-logger -i writes LOG_FILE.00, .01, ...: one file per logger
  # start (each run, each respawn); nothing is overwritten.
  LOG_FILE: ${LOG_DIR}/run.lcmlog
  SYNTHETIC_SCRIPT: top_grasp  # the synthetic operator's script (see synteleop/synthetic_operator.py)
  CLOSE_AT: "8.8"  # when the synthetic operator starts to close the hand, seconds after the arm starts
  # The demo's scripted arm and synthetic operator follow the simulation's clock (sim) or the wall clock
  # (wall): on sim, a loaded host slows the run down but does not change what happens in it.
  DEMO_CLOCK: sim
  MESHCAT: "on"  # the simulation's Meshcat page: on or off
  SIM_SUMMARY: out/logs/sim_summary.json  # the simulation writes its summary (objects, latency) here at exit
  K: 0  # synergies of the trial group's retargeting service (0 = all DOF)
  # The trial group's arm commander and retargeting configs; "" = their defaults. `synteleop experiment
  # --operator camera` writes them: the object's grasp point and hand turn, and the experiment's map.
  ARM_CONFIG: ""
  RETARGET_CONFIG: ""
  # What drives the teleop group's arm: sliders (the page's), wrist (the hand's pose on HAND_POSE,
  # behind the clutch) or script.
  ARM_SOURCE: sliders
  PROMPT: "Close your hand around the object when the arm stops above it; keep it closed while it rises."
  # Local copy of Drake's drake_models package (the environment variable of the
  # same name wins): without it Drake would try to download the models. The
  # default is ../shared beside a checkout (processes/ is one level down).
  SYNTELEOP_DRAKE_MODELS: ${CONFIG_DIR}/../../shared/drake_models

default: [teleop]

commands:
  - name: logger
    # -i (increment); the long form --increment of lcm 1.5.3 swallows the next argument.
    exec: ["${BIN_DIR}/lcm-logger", "--lcm-url=${LCM_URL}", "--quiet", "-i", "${LOG_FILE}"]
    create_dirs: ["${LOG_DIR}"]
    stop_signal: SIGINT  # lcm-logger flushes and closes the log on SIGINT
    stop_time_allowed: 5
    auto_respawn: on_failure

groups:
  - name: core
    commands:
      - name: sim
        exec: ["${PYTHON}", "-m", "synteleop.cli", "sim", "--lcm-url", "${LCM_URL}", "--config", "${SIM_CONFIG}",
               "--meshcat", "${MESHCAT}", "--summary", "${SIM_SUMMARY}"]
        env: &drake {SYNTELEOP_DRAKE_MODELS: "${SYNTELEOP_DRAKE_MODELS}"}
        auto_respawn: true
        stop_time_allowed: 7
      - name: retarget
        exec: ["${PYTHON}", "-m", "synteleop.cli", "retarget", "--lcm-url", "${LCM_URL}"]
        env: *drake
        auto_respawn: true
        stop_time_allowed: 3

  # Live teleoperation: the hand in front of the camera, the arm on sliders (--set ARM_SOURCE=wrist:
  # the arm follows the hand).
  - name: teleop
    include: [logger, core]
    commands:
      - name: tracker
        exec: ["${PYTHON}", "-m", "synteleop.cli", "tracker", "--lcm-url", "${LCM_URL}", "--camera", "${CAMERA}",
               "--intrinsics", "${CAMERA_INTRINSICS}"]
        env: *drake
        auto_respawn: true
        stop_time_allowed: 3
      - name: arm
        exec: ["${PYTHON}", "-m", "synteleop.cli", "arm", "--lcm-url", "${LCM_URL}", "--source", "${ARM_SOURCE}"]
        env: *drake
        auto_respawn: true
        stop_time_allowed: 3
        headless: skip  # the slider window needs a display

  # Scripted demo: the published arm trajectory and a synthetic operator that
  # starts its script when the arm starts (--start-on iiwa_command), both on
  # the simulation's clock (DEMO_CLOCK). The arm
  # exits 0 when its trajectory is done (on_failure: respawned only when it
  # crashes or is killed); the script then stops everything. Run it with
  # `synteleop demo`, which sets SIM_CONFIG to the demo's scene (sim/scene_cube.yaml).
  - name: demo
    include: [logger, core]
    commands:
      - name: arm-scripted
        exec: ["${PYTHON}", "-m", "synteleop.cli", "arm", "--lcm-url", "${LCM_URL}",
               "--scripted", "--sim-config", "${SIM_CONFIG}", "--clock", "${DEMO_CLOCK}"]
        env: *drake
        auto_respawn: on_failure
        stop_time_allowed: 3
      - name: tracker-synthetic
        exec: ["${PYTHON}", "-m", "synteleop.cli", "tracker", "--lcm-url", "${LCM_URL}",
               "--synthetic", "${SYNTHETIC_SCRIPT}", "--close-at", "${CLOSE_AT}", "--start-on", "iiwa_command",
               "--clock", "${DEMO_CLOCK}"]
        env: *drake
        auto_respawn: on_failure
        stop_time_allowed: 3

  # One trial of the grasp-and-lift experiment with a live operator
  # (`synteleop experiment --operator camera` runs it once per trial with the
  # trial's scene, k and log file).
  - name: trial
    commands:
      - name: trial-logger
        exec: ["${BIN_DIR}/lcm-logger", "--lcm-url=${LCM_URL}", "--quiet", "-i", "${LOG_FILE}"]
        create_dirs: ["${LOG_DIR}"]
        stop_signal: SIGINT
        stop_time_allowed: 5
      - name: trial-sim
        exec: ["${PYTHON}", "-m", "synteleop.cli", "sim", "--lcm-url", "${LCM_URL}", "--config", "${SIM_CONFIG}",
               "--meshcat", "${MESHCAT}", "--summary", "${SIM_SUMMARY}"]
        env: *drake
        stop_time_allowed: 7
      - name: trial-retarget
        exec: ["${PYTHON}", "-m", "synteleop.cli", "retarget", "--lcm-url", "${LCM_URL}", "--k", "${K}",
               "--config", "${RETARGET_CONFIG}"]
        env: *drake
        auto_respawn: true
        stop_time_allowed: 3
      - name: trial-tracker
        exec: ["${PYTHON}", "-m", "synteleop.cli", "tracker", "--lcm-url", "${LCM_URL}", "--camera", "${CAMERA}",
               "--intrinsics", "${CAMERA_INTRINSICS}"]
        env: *drake
        auto_respawn: true
        stop_time_allowed: 3
      - name: trial-arm
        exec: ["${PYTHON}", "-m", "synteleop.cli", "arm", "--lcm-url", "${LCM_URL}", "--scripted",
               "--sim-config", "${SIM_CONFIG}", "--prompt", "${PROMPT}", "--config", "${ARM_CONFIG}"]
        env: *drake
        auto_respawn: on_failure
        stop_time_allowed: 3

scripts:
  # Record a whole scripted run: exits 0 iff the scripted arm finished with 0
  # and no required process failed.
  - name: demo
    steps:
      - start: logger
      - start: sim
      - start: retarget
      - start: arm-scripted
      - start: tracker-synthetic
      - wait: arm-scripted
        until: exited
        timeout: 180
      - stop: demo
  # One live experiment trial: everything up, the scripted arm runs once, then all stop.
  - name: trial
    steps:
      - start: trial-logger
      - start: trial-sim
      - start: trial-retarget
      - start: trial-tracker
      - start: trial-arm
      - wait: trial-arm
        until: exited
        timeout: 300
      - stop: trial
