"""`synteleop export`: golden logs -> a LeRobot v3.0 dataset; the round trip preserves every value."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from synteleop.tools import export, logio

GOLDEN = Path(__file__).resolve().parent / "golden"
LOGS = [GOLDEN / "cube_grasp.lcmlog", GOLDEN / "postures.lcmlog"]


@pytest.fixture
def pyarrow():
    import pyarrow

    return pyarrow


def test_round_trip_preserves_every_value(pyarrow, drake_models_dir, tmp_path):
    from synteleop import cli

    out = tmp_path / "dataset"
    assert cli.main(["export", *map(str, LOGS), "--out", str(out), "--fps", "20", "--task", "grasp the cube"]) == 0
    dataset = export.load_dataset(out)
    info = dataset.info
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 2 and info["fps"] == 20
    assert dataset.tasks == [{"task_index": 0, "task": "grasp the cube"}]
    total = 0
    width, objects = export.shared_shapes(LOGS)
    assert (width, objects) == (2, ["cube"])
    for index, path in enumerate(LOGS):
        expected = export.build_episode(path, fps=20, synergy_width=width, object_names=objects)
        got = dataset.episode(index)
        n = len(expected.columns["frame_index"])
        row = dataset.episodes[index]
        assert (row["length"], row["dataset_from_index"], row["dataset_to_index"]) == (n, total, total + n)
        assert row["success"] is expected.meta["success"] and row["synteleop"]["source_log"] == path.name
        for name, values in expected.columns.items():
            assert got[name].dtype == values.dtype, name
            assert got[name].shape == values.shape, name
            assert np.array_equal(got[name], values), name  # bit for bit: no NaN anywhere to excuse
        assert np.array_equal(got["episode_index"], np.full(n, index))
        assert np.array_equal(got["index"], np.arange(total, total + n))
        assert got["next.done"][-1] and not got["next.done"][:-1].any()
        assert sorted(got) == sorted(info["features"])
        for feature in info["features"].values():
            if feature["names"]:
                assert len(feature["names"]) == feature["shape"][0]
        total += n
    assert info["total_frames"] == total


def test_missing_values_are_zero_and_flagged_invalid(pyarrow, drake_models_dir):
    """The hand-only log has no robot state, k = 0 frames have no coefficients: 0.0 and valid False, never NaN."""
    postures = export.build_episode(LOGS[1], fps=20)
    c = postures.columns
    assert not c["valid.observation.state"].any() and not c["observation.state"].any()
    assert "IIWA_STATUS" in postures.meta["channels_missing"] and postures.meta["success"] is None
    assert postures.meta["synergy_k"] == [0, 2]
    valid = c["valid.observation.synergy_coefficients"]
    assert valid.any() and not valid.all()  # k = 2 half-way: coefficients after the switch only
    assert not c["observation.synergy_coefficients"][~valid].any()
    for name in export.VECTOR_FEATURES:
        assert np.isfinite(c[name]).all(), name
    # A width-0 feature is left out: no log with an object -> no object pose in the features.
    assert "observation.object_pose" not in export.feature_spec(postures)
    assert "valid.observation.object_pose" not in export.feature_spec(postures)


def test_success_is_the_lift_verdict_with_the_palm(pyarrow, drake_models_dir):
    """The cube grasp is lifted; the same rise with the palm 0.5 m away from the object is not (measures.lifted)."""
    from pydrake.math import RigidTransform

    from synteleop.sim.config import load_sim_config
    from synteleop.tools.trial_log import robot_hand_pose

    episode = export.build_episode(LOGS[0], fps=20)
    assert episode.meta["success"] is True and episode.meta["lift_height_m"]["cube"] > 0.15
    near = robot_hand_pose(load_sim_config(None))
    assert export.lift_label(LOGS[0], ["cube"], hand_pose=near)["success"] is True
    away = RigidTransform([0.0, 0.5, 0.0])
    far = export.lift_label(LOGS[0], ["cube"], hand_pose=lambda q: away @ near(q))
    assert far["success"] is False and far["lift_height_m"] == episode.meta["lift_height_m"]
    assert export.lift_label(LOGS[1], [], None)["success"] is None


def test_fps_must_be_an_integer(pyarrow, tmp_path):
    with pytest.raises(ValueError, match="integer"):
        export.export_logs(LOGS[1:], tmp_path / "d", fps=20.5)


def test_cube_episode_values_come_from_the_log(pyarrow, drake_models_dir):
    """Frame k holds the newest message at or before t_k: checked against the decoded log directly."""
    episode = export.build_episode(LOGS[0], fps=20)
    events, _ = logio.read_log(LOGS[0])
    decoder = logio.Decoder()
    meta = episode.meta
    assert meta["basis_id"] and meta["synergy_k"] == [0]
    frames = episode.columns["log_utime"]
    assert frames[0] == 0 and np.all(np.diff(frames) == 50_000)
    for k in (0, 37, len(frames) - 1):
        t = frames[k]
        last = {}
        for e in events:
            if e.timestamp <= t:
                last[e.channel] = e
        arm_cmd = decoder.decode(last["IIWA_COMMAND"]).joint_position
        hand_cmd = decoder.decode(last["ALLEGRO_COMMAND"]).joint_position
        assert list(episode.columns["action"][k]) == list(arm_cmd) + list(hand_cmd)
        hand = decoder.decode(last["ALLEGRO_STATUS"])
        assert list(episode.columns["observation.state"][k][7:]) == list(hand.joint_position_measured)
        obj = decoder.decode(last["OBJECT_STATE"])
        assert list(episode.columns["observation.object_pose"][k]) == list(obj.position[0]) + list(obj.quaternion[0])


def test_export_without_pyarrow_says_what_to_add(monkeypatch, tmp_path, capsys):
    import builtins

    real_import = builtins.__import__

    def no_pyarrow(name, *args, **kwargs):
        if name.startswith("pyarrow"):
            raise ImportError("no pyarrow")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    from synteleop import cli

    assert cli.main(["export", str(LOGS[1]), "--out", str(tmp_path / "d")]) == 1
    assert "pyarrow" in capsys.readouterr().err


@pytest.mark.parametrize(
    "case, message",
    [("missing_log", "no such log"), ("out_is_a_file", "is a file"), ("missing_sim_config", "No such file")],
)
def test_export_bad_paths_are_one_line_errors(pyarrow, tmp_path, capsys, case, message):
    from synteleop import cli

    argv = ["export", str(LOGS[1]), "--out", str(tmp_path / "d")]
    if case == "missing_log":
        argv[1] = str(tmp_path / "absent.lcmlog")
    elif case == "out_is_a_file":
        (tmp_path / "d").write_text("")
    else:
        argv += ["--sim-config", str(tmp_path / "absent.yaml")]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("export: ") and message in err and len(err.strip().splitlines()) == 1


def test_export_refuses_a_folder_with_files(pyarrow, tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "old.parquet").write_bytes(b"")
    with pytest.raises(ValueError, match="not empty"):
        export.export_logs(LOGS[1:], tmp_path / "d")
