"""The closed-loop operator's rules (synteleop.visual_operator), on a two-joint toy movement."""

import numpy as np
import pytest

from synteleop.config import ConfigError, load_config, packaged
from synteleop.visual_operator import Seen, VisualFeedbackConfig, VisualFeedbackOperator

# Joint 0 flexes 0 -> 1 rad over the movement, joint 1 extends 0 -> -0.5 rad.
MOVEMENT = np.stack([np.linspace(0.0, 1.0, 11), np.linspace(0.0, -0.5, 11)], axis=1)
LOWER, UPPER = np.array([-1.0, -1.0]), np.array([2.5, 1.0])


def run(seen_at, until: float, config=None, dt: float = 0.01):
    """Step the operator at dt, feeding seen_at(t) -> Seen every step; returns (operator, [(t, posture)])."""
    op = VisualFeedbackOperator(MOVEMENT, config or VisualFeedbackConfig(), LOWER, UPPER)
    out = []
    for i in range(int(round(until / dt)) + 1):
        t = i * dt
        op.observe(seen_at(t))
        out.append((t, op(t)))
    return op, out


def test_waits_for_the_hold_then_plays_the_movement_once_over_grasp_s_after_the_delay():
    op, out = run(lambda t: Seen(t, "hold" if t >= 1.0 else "descend"), until=2.3)
    postures = dict(out)
    assert postures[1.1][0] == 0.0  # the hold is seen only 0.2 s later
    assert op.events[0][0] == pytest.approx(1.2)
    assert postures[1.7][0] == pytest.approx(0.5, abs=0.02)  # half the movement in half of grasp_s (1 s)
    assert postures[2.2][0] == pytest.approx(1.0, abs=0.02)  # played out; closing further starts here
    assert postures[2.2][1] == pytest.approx(-0.5, abs=1e-9)


def test_without_a_grasp_it_closes_further_only_the_closing_joints_within_the_human_range():
    op, out = run(lambda t: Seen(t, "hold"), until=5.0)
    final = out[-1][1]
    assert op.amplitude == pytest.approx(VisualFeedbackConfig().max_amplitude)
    assert final[0] == pytest.approx(2.5)  # 3 x 1 rad, clipped to the upper range 2.5
    assert final[1] == pytest.approx(-0.5)  # the extending joint keeps its recorded excursion


def test_a_seen_grasp_stops_the_closing_and_adds_the_squeeze():
    grasp_at = 1.5
    op, out = run(lambda t: Seen(t, "hold", ("index", "thumb") if t >= grasp_at else ()), until=3.0)
    postures = dict(out)
    stop = postures[round(grasp_at + 0.2, 2)][0]  # played out at 1.2 s, then closing further (amplitude 1.5)
    assert stop == pytest.approx(1.5, abs=0.02)
    assert postures[3.0][0] == pytest.approx(stop + 0.3 * 1.0, abs=0.02)  # + squeeze x the 1 rad excursion
    assert [e for _, e in op.events] == ["start closing", "grasp seen: squeeze"]


def test_one_digit_or_the_palm_alone_is_not_a_grasp():
    assert not Seen(0.0, "hold", ("thumb",)).grasp
    assert not Seen(0.0, "hold", ("index", "palm")).grasp
    assert Seen(0.0, "hold", ("middle", "thumb")).grasp


def test_slip_during_the_rise_squeezes_harder_and_not_before():
    def seen(t):
        p = (0.0, 0.0, 0.0) if t < 2.0 else (0.0, 0.0, -0.01)
        return Seen(t, "hold" if t < 1.9 else "rise", ("index", "thumb"), p_HO=p)

    op, _ = run(seen, until=3.0)
    events = [e for _, e in op.events]
    assert events == ["start closing", "grasp seen: squeeze", "slip seen: squeeze harder"]
    assert op.amplitude == pytest.approx(1.0 + 0.3 + 0.2)


def test_it_never_reads_the_future():
    """Two runs that differ only after t = 2 s give the same postures up to 2.2 s (the delay)."""
    _, a = run(lambda t: Seen(t, "hold"), until=3.0)
    _, b = run(lambda t: Seen(t, "hold", ("index", "thumb") if t > 2.0 else ()), until=3.0)
    before = [i for i, (t, _) in enumerate(a) if t <= 2.2]
    assert all(np.array_equal(a[i][1], b[i][1]) for i in before)
    assert not np.array_equal(a[-1][1], b[-1][1])


def test_the_shipped_config_loads_and_a_delay_below_human_is_refused(tmp_path):
    config = load_config(VisualFeedbackConfig, packaged("operator_visual.yaml"))
    assert config.delay_s >= 0.2
    bad = tmp_path / "op.yaml"
    bad.write_text("delay_s: 0.05\n")
    with pytest.raises(ConfigError, match="delay_s"):
        load_config(VisualFeedbackConfig, bad)
