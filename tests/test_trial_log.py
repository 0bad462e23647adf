"""Verdicts from a trial's log (tools.trial_log) agree with the verdicts the stepped trial computed.

One experiment trial (the scripted top grasp of the cube, which lifts it) is run with its log; the
log-based measure of that log must give the same grasp and lift verdicts, the same height trace and
the same palm distances (forward kinematics of the logged joints against the plant's own frame pose).
The camera mode of the experiment uses this measure on its live trials' logs.
"""

import dataclasses

import numpy as np
import pytest

from synteleop.sim.arm_plan import protocol_trajectory
from synteleop.tools import experiment, trial_log
from synteleop.tools.experiment import TrialSpec, run_one


@pytest.fixture(scope="module")
def lifted_trial(tmp_path_factory, drake_models_dir):
    out = tmp_path_factory.mktemp("trial")
    spec = TrialSpec("cube_mu0.8", "all", 0, 3, "top_grasp", "pd", 0.002, 0.01, str(out), True)
    row = run_one(spec)
    assert not row["error"], row["error"]
    stem = out / "logs" / "cube_mu0.8_all_000.lcmlog"
    return row, trial_log.log_files(stem), out


@pytest.mark.slow
def test_log_verdict_matches_the_stepped_trial(lifted_trial):
    row, files, _ = lifted_trial
    assert files, "the trial wrote no log"
    config = experiment._base_sim_config()
    got = trial_log.measure(files, config, protocol_trajectory().rise_start)
    assert row["lifted"] and row["grasped"]  # the case is one that lifts, so agreement is not trivially False
    assert (got["grasped"], got["lifted"]) == (row["grasped"], row["lifted"])
    assert got["lift_height_m"] == pytest.approx(row["lift_height_m"], abs=1e-12)
    trace = experiment.row_trace(got["trace"])
    assert len(trace["t"]) == len(row["trace"]["t"]) > 50
    np.testing.assert_allclose(trace["t"], row["trace"]["t"], atol=1e-9)
    np.testing.assert_allclose(trace["height"], row["trace"]["height"], atol=1e-12)
    assert got["final_palm_distance_m"] == pytest.approx(row["final_palm_distance_m"], abs=1e-6)
    assert got["rise_start_s"] == pytest.approx(protocol_trajectory().rise_start, abs=1e-6)


@pytest.mark.slow
def test_a_late_rise_start_changes_the_grasp_sample(lifted_trial):
    """The grasp is read at the rise start: a rise start past the log's end has no contact sample."""
    _, files, _ = lifted_trial
    got = trial_log.measure(files, experiment._base_sim_config(), 1e3)
    assert got["grasped"] is None and got["lifted"] is False


@pytest.mark.slow
def test_camera_verdict_comes_from_the_log_or_says_why_not(lifted_trial, tmp_path):
    row, files, out = lifted_trial
    scene = tmp_path / "scene.yaml"
    scene.write_text("objects: []\n")
    from synteleop.processes.arm import ArmConfig

    rise_start = ArmConfig().trajectory.rise_start
    verdict = experiment.camera_verdict(out / "logs" / "cube_mu0.8_all_000.lcmlog", scene, {}, rise_start)
    expected = trial_log.measure(files, experiment._base_sim_config(), rise_start)
    assert verdict["verdict"] == "log"
    assert verdict["lifted"] == expected["lifted"]
    assert verdict["trace"] == experiment.row_trace(expected["trace"]) and len(verdict["trace"]["t"]) > 50
    summary = {"objects": {"cube": {"lifted": True, "rise_m": 0.2}}}
    missing = experiment.camera_verdict(tmp_path / "absent.lcmlog", scene, summary, rise_start)
    assert missing["verdict"].startswith("simulation summary (no log")
    assert missing["lifted"] is True and missing["grasped"] is None and missing["lift_height_m"] == 0.2
    assert set(missing) == set(verdict)  # the same columns: a session mixing both writes one table


def test_any_failure_of_the_log_measure_falls_back_with_its_reason(tmp_path, monkeypatch):
    log = tmp_path / "t.lcmlog"
    log.write_bytes(b"")
    scene = tmp_path / "scene.yaml"
    scene.write_text("objects: []\n")

    def broken(*args, **kwargs):
        raise KeyError("joint_position_measured")

    monkeypatch.setattr(trial_log, "measure", broken)
    got = experiment.camera_verdict(log, scene, {"objects": {"cube": {"lifted": False, "rise_m": 0.01}}}, 7.3)
    assert got["verdict"] == "simulation summary (KeyError: 'joint_position_measured')"
    assert got["lifted"] is False and np.isnan(got["final_palm_distance_m"])


def test_a_log_without_a_needed_channel_is_an_error_naming_it(tmp_path):
    from synteleop.sim.config import SimConfig
    from synteleop.tools.logio import Event, write_log

    path = write_log(tmp_path / "empty.lcmlog", [Event(0, "OTHER", b"12345678")])
    config = SimConfig()
    with pytest.raises(trial_log.TrialLogError, match="no OBJECT_STATE messages"):
        trial_log.measure([path], config, 1.0, hand_pose=lambda q: None)
    channels = dataclasses.replace(config.lcm.channels, object_state="OTHER")
    renamed = dataclasses.replace(config, lcm=dataclasses.replace(config.lcm, channels=channels))
    with pytest.raises(trial_log.TrialLogError, match="no OTHER messages"):
        trial_log.measure([path], renamed, 1.0, hand_pose=lambda q: None)


def test_log_files_finds_the_logger_numbered_files(tmp_path):
    for suffix in (".01", ".00", ".tmp"):
        (tmp_path / f"a.lcmlog{suffix}").write_bytes(b"")
    assert [p.name for p in trial_log.log_files(tmp_path / "a.lcmlog")] == ["a.lcmlog.00", "a.lcmlog.01"]
    (tmp_path / "b.lcmlog").write_bytes(b"")
    assert trial_log.log_files(tmp_path / "b.lcmlog") == [tmp_path / "b.lcmlog"]
    assert trial_log.log_files(tmp_path / "c.lcmlog") == []
