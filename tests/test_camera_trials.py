"""Live (camera) trials: what `synteleop experiment --operator camera` hands each `synteleop up --script trial`.

The live processes are not started here (subprocess.call is replaced): the test checks that the files a trial
gets load into the processes' own configs with the simulated trials' grasp and the experiment's retargeting,
and that the shipped procman config passes them on.
"""

import argparse
import subprocess

import numpy as np

from synteleop import cli
from synteleop.config import load_config
from synteleop.processes import arm, retarget
from synteleop.retarget_core import RetargetConfig
from synteleop.sim.objects import QUARTER_TURN
from synteleop.tools import experiment, procman, up


def _run_camera(tmp_path, monkeypatch, *argv):
    """The `--set NAME=VALUE` pairs of every `synteleop up` a camera experiment would run."""
    calls = []
    monkeypatch.setattr(subprocess, "call", lambda command: calls.append(command) or 0)
    out = tmp_path / "camera"
    code = cli.main(["experiment", "--operator", "camera", "--no-wait", "--trials", "1", "--out", str(out), *argv])
    assert code == 0
    return [dict(c[i + 1].split("=", 1) for i, word in enumerate(c) if word == "--set") for c in calls]


def test_a_live_trial_flies_the_objects_grasp_and_runs_the_experiments_map(tmp_path, monkeypatch, drake_models_dir):
    objects = ["ycb:010_potted_meat_can", "sphere_mu0.8"]
    args = ["--object", objects[0], "--object", objects[1], "--conditions", "2", "--map", "coupled"]
    trials = _run_camera(tmp_path, monkeypatch, *args)
    assert len(trials) == 2
    for key, sets in zip(objects, trials, strict=True):
        preset = experiment.object_setup(key)
        config = load_config(arm.ArmConfig, sets["ARM_CONFIG"])
        config.validate()
        assert config.p_HG == list(preset.center_in_hand)
        assert config.trajectory.top_yaw == preset.hand_yaw
        assert config.trajectory.approach == "top"
        assert config.trajectory.hold_s == arm.ArmConfig().trajectory.hold_s  # the live pace, not the protocol's
        service = load_config(RetargetConfig, sets["RETARGET_CONFIG"])
        assert (service.map_file, service.retargeter, service.synergy_space) == ("coupled", "direct", "human")
        assert sets["K"] == "2"
    # The turned can and the sphere are grasped elsewhere than the arm's default (the cube's) point.
    assert load_config(arm.ArmConfig, trials[0]["ARM_CONFIG"]).trajectory.top_yaw == QUARTER_TURN
    assert all(load_config(arm.ArmConfig, s["ARM_CONFIG"]).p_HG != arm.ArmConfig().p_HG for s in trials)


def test_a_live_trial_flies_the_side_approach_with_the_objects_box(tmp_path, monkeypatch, drake_models_dir):
    (sets,) = _run_camera(tmp_path, monkeypatch, "--object", "mustard", "--conditions", "all", "--approach", "side")
    trajectory = load_config(arm.ArmConfig, sets["ARM_CONFIG"]).trajectory
    assert trajectory.approach == "side" and trajectory.chosen_approach() == "side"
    assert len(trajectory.object_size) == 3 and np.all(np.asarray(trajectory.object_size) > 0.01)
    rows = (tmp_path / "camera" / "results.csv").read_text().splitlines()
    assert rows[0].split(",").count("approach") == 1 and ",side," in rows[1]


def test_the_trial_group_passes_the_configs_and_runs_with_the_defaults_without_them(tmp_path):
    shipped = procman.load(up.SHIPPED_CONFIG)
    given = procman.resolve(shipped, {"ARM_CONFIG": "a.yaml", "RETARGET_CONFIG": "r.yaml"})
    for command, path in (("trial-arm", "a.yaml"), ("trial-retarget", "r.yaml")):
        argv = list(given[command].argv)
        assert argv[argv.index("--config") + 1] == path
    default = procman.resolve(shipped, {})
    for command, module in (("trial-arm", arm), ("trial-retarget", retarget)):
        argv = list(default[command].argv)
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        parsed = parser.parse_args(argv[argv.index(command.split("-")[1]) + 1 :])
        assert parsed.config is None  # "" = the defaults, not a missing file
