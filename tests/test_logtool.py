"""`synteleop log info` / `log plot` on the golden logs and on a damaged log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from synteleop import cli
from synteleop.tools import logio, logtool

GOLDEN = Path(__file__).resolve().parent / "golden"


def test_info_counts_rates_and_span(capsys):
    assert cli.main(["log", "info", str(GOLDEN / "cube_grasp.lcmlog"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    channels = info["channels"]
    assert info["span_s"] == pytest.approx(8.5)
    assert channels["IIWA_COMMAND"]["type"] == "lcmt_iiwa_command"
    assert channels["ALLEGRO_COMMAND"]["type"] == "lcmt_allegro_command"
    assert channels["IIWA_STATUS"]["rate_hz"] == pytest.approx(20.0)
    assert channels["IIWA_COMMAND"]["rate_hz"] == pytest.approx(50.0)
    assert channels["HAND_LANDMARKS"]["count"] == channels["ALLEGRO_COMMAND"]["count"]
    assert info["decode_errors"] == 0 and info["unknown_events"] == 0 and not info["problems"]


def test_info_reports_damage(tmp_path, capsys):
    events, _ = logio.read_log(GOLDEN / "postures.lcmlog")
    bad = logio.Event(events[3].timestamp, "HAND_LANDMARKS", events[3].data[:30])
    other = logio.Event(events[3].timestamp, "NOT_OURS", b"\x07" * 20)
    data = logio.encode_events(events[:3] + [bad, other] + events[3:10])
    path = tmp_path / "damaged.lcmlog"
    path.write_bytes(data + logio.encode_events(events[10:11])[:25])
    assert cli.main(["log", "info", str(path)]) == 0
    printed = capsys.readouterr().out
    assert "decode errors: 1, unknown-type events: 1, truncated tail: 25 bytes" in printed
    info = logtool.log_info(path)
    assert info["channels"]["NOT_OURS"]["type"] is None
    assert info["channels"]["HAND_LANDMARKS"]["decode_errors"] == 1


def test_plot_writes_png(tmp_path):
    out = tmp_path / "cube.png"
    assert cli.main(["log", "plot", str(GOLDEN / "cube_grasp.lcmlog"), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    out2 = tmp_path / "synergy.png"
    args = [
        "log",
        "plot",
        str(GOLDEN / "postures.lcmlog"),
        "--channels",
        "SYNERGY_STATE",
        "HAND_ANGLES",
        "--out",
        str(out2),
    ]
    assert cli.main(args) == 0
    assert out2.exists()
    # Nothing plottable is an error message, not a traceback.
    assert (
        cli.main(["log", "plot", str(GOLDEN / "postures.lcmlog"), "--channels", "OBJECT_STATE", "--out", str(out2)])
        == 1
    )


def test_plot_draws_the_wrist_pose(tmp_path):
    """HAND_POSE in a log: p_CH per axis with gaps at rejected frames, each rejected frame ticked at the foot."""
    import lcm
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from synteleop.tools.logtool import _plot_hand_pose, streams
    from synteleop_lcm import hand_pose_t

    path = tmp_path / "pose.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for k in range(30):
        msg = hand_pose_t()
        msg.utime = msg.capture_utime = 1_000_000 + k * 33_333
        msg.frame_index, msg.valid = k, k % 10 != 5
        msg.reject_reason = "" if msg.valid else "jump"
        msg.p_CH = [0.01 * k, 0.05, 0.6]
        msg.R_CH = np.eye(3).tolist()
        log.write_event(msg.utime, "HAND_POSE", msg.encode())
    log.close()
    t, msgs = streams(path, ("HAND_POSE",))["HAND_POSE"]
    assert len(msgs) == 30
    fig, ax = plt.subplots()
    _plot_hand_pose(ax, t, msgs)
    lines = {line.get_label(): line for line in ax.get_lines()}
    x = np.asarray(lines["p_CH x"].get_ydata(), float)
    assert np.isnan(x[[5, 15, 25]]).all() and np.isfinite(np.delete(x, [5, 15, 25])).all()
    assert len(lines["rejected"].get_xdata()) == 3
    plt.close(fig)
    out = tmp_path / "pose.png"
    assert cli.main(["log", "plot", str(path), "--channels", "HAND_POSE", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
