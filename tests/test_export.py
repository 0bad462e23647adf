"""`synteleop export`: golden logs -> a LeRobot v2.1 dataset; the round trip preserves every value."""

from __future__ import annotations

import json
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


def test_round_trip_preserves_every_value(pyarrow, tmp_path):
    from synteleop import cli

    out = tmp_path / "dataset"
    assert cli.main(["export", *map(str, LOGS), "--out", str(out), "--fps", "20", "--task", "grasp the cube"]) == 0
    dataset = export.load_dataset(out)
    info = dataset.info
    assert info["codebase_version"] == "v2.1" and info["total_episodes"] == 2 and info["fps"] == 20
    assert dataset.tasks == [{"task_index": 0, "task": "grasp the cube"}]
    total = 0
    width = max(export.build_episode(p).columns["observation.synergy_coefficients"].shape[1] for p in LOGS)
    for index, path in enumerate(LOGS):
        expected = export.build_episode(path, fps=20, synergy_width=width, object_names=["cube"])
        got = dataset.episode(index)
        n = len(expected.columns["frame_index"])
        assert dataset.episodes[index]["length"] == n
        for name, values in expected.columns.items():
            assert got[name].dtype == values.dtype, name
            assert got[name].shape == values.shape, name
            assert np.array_equal(got[name], values, equal_nan=values.dtype.kind == "f"), name
        assert np.array_equal(got["episode_index"], np.full(n, index))
        assert np.array_equal(got["index"], np.arange(total, total + n))
        assert got["next.done"][-1] and not got["next.done"][:-1].any()
        for name, feature in info["features"].items():
            assert name in got, name
            if feature["names"]:
                assert len(feature["names"]) == feature["shape"][0]
        total += n
    assert info["total_frames"] == total
    # The meta files are JSON lines a LeRobot reader parses.
    stats = [json.loads(line) for line in (out / "meta" / "episodes_stats.jsonl").read_text().splitlines()]
    assert stats[0]["stats"]["action"]["count"] == [dataset.episodes[0]["length"]]


def test_cube_episode_values_come_from_the_log(pyarrow):
    """Frame k holds the newest message at or before t_k: checked against the decoded log directly."""
    episode = export.build_episode(LOGS[0], fps=20)
    events, _ = logio.read_log(LOGS[0])
    decoder = logio.Decoder()
    meta = episode.meta
    assert meta["success"] is True and meta["lift_height_m"] > 0.15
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
    # The hand-only log has no robot state: NaN, and listed as missing.
    postures = export.build_episode(LOGS[1], fps=20)
    assert np.isnan(postures.columns["observation.state"]).all()
    assert "IIWA_STATUS" in postures.meta["channels_missing"] and postures.meta["success"] is None
    assert postures.meta["synergy_k"] == [0, 2]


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
    assert "pyarrow" in capsys.readouterr().out
