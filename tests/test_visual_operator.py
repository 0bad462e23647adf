"""The closed-loop operator's rules (synteleop.visual_operator), on a toy movement."""

import numpy as np
import pytest

from synteleop.config import ConfigError, load_config, packaged
from synteleop.joints import JOINT_INDEX
from synteleop.visual_operator import Seen, VisualFeedbackConfig, VisualFeedbackOperator

THUMB_ROT, THUMB_IP, INDEX = JOINT_INDEX["thumb_cmc_rotation"], JOINT_INDEX["thumb_ip"], JOINT_INDEX["index_mcp"]
# Over the movement the thumb rotation and the index MCP close 0 -> 1 rad, the thumb IP extends 0 -> -0.5 rad.
MOVEMENT = np.zeros((11, 20))
MOVEMENT[:, THUMB_ROT] = MOVEMENT[:, INDEX] = np.linspace(0.0, 1.0, 11)
MOVEMENT[:, THUMB_IP] = np.linspace(0.0, -0.5, 11)
LOWER, UPPER = np.full(20, -1.0), np.full(20, 2.5)
CONFIG = VisualFeedbackConfig(grasp_s=1.0, close_rate=1.0)


def run(seen_at, until: float, config=CONFIG, dt: float = 0.01, movement=MOVEMENT):
    """Step the operator at dt, feeding seen_at(t) -> Seen every step; returns (operator, {t: posture})."""
    op = VisualFeedbackOperator(movement, config, LOWER, UPPER)
    out = {}
    for i in range(int(round(until / dt)) + 1):
        t = round(i * dt, 2)
        op.observe(seen_at(t))
        out[t] = op(t)
    return op, out


def test_waits_for_the_hold_then_plays_the_thumb_first_after_the_delay():
    op, q = run(lambda t: Seen(t, "hold" if t >= 1.0 else "descend"), until=2.3)
    assert q[1.1][THUMB_ROT] == 0.0  # the hold is seen only 0.2 s later
    assert op.events[0][0] == pytest.approx(1.2)
    assert q[1.7][THUMB_ROT] == pytest.approx(0.5, abs=0.02)  # half the thumb's part in half of grasp_s
    assert q[2.19][THUMB_ROT] == pytest.approx(1.0, abs=0.02)
    assert q[2.19][THUMB_IP] == pytest.approx(-0.5, abs=0.02)
    assert q[2.19][INDEX] == 0.0  # the fingers wait for the thumb


def test_without_contact_each_part_closes_to_the_limit_and_extending_joints_keep_their_excursion():
    op, q = run(lambda t: Seen(t, "hold"), until=8.0)
    assert op.amplitude == op.thumb_amplitude == pytest.approx(CONFIG.max_amplitude)
    assert q[8.0][THUMB_ROT] == q[8.0][INDEX] == pytest.approx(2.5)  # 3 x 1 rad, clipped to the range
    assert q[8.0][THUMB_IP] == pytest.approx(-0.5)
    # The hold is seen at 0.2 s, the thumb's part plays out at 1.2 s and reaches amplitude 3 at 3.2 s;
    # only then do the fingers play.
    assert q[3.1][INDEX] == 0.0 and q[3.8][INDEX] > 0.3


def test_a_touching_thumb_stops_closing_and_lets_the_fingers_go():
    op, q = run(lambda t: Seen(t, "hold", ("thumb",) if t >= 1.5 else ()), until=4.5)
    assert op.thumb_amplitude == pytest.approx(1.0 + 0.5, abs=0.02)  # closing from 1.2 s until the touch is seen
    assert q[4.5][THUMB_ROT] == pytest.approx(1.5, abs=0.02)
    assert q[4.5][INDEX] > 0.5


def test_a_seen_grasp_squeezes_both_parts():
    op, _ = run(lambda t: Seen(t, "hold", ("index", "thumb") if t >= 1.5 else ("thumb",) if t >= 1.0 else ()), until=4)
    assert [e for _, e in op.events] == ["start closing", "grasp seen: squeeze"]
    assert op.thumb_amplitude == pytest.approx(1.0 + 0.3, abs=0.02)
    assert op.amplitude == pytest.approx(1.0 + 0.3, abs=0.02)


def test_one_digit_or_the_palm_alone_is_not_a_grasp():
    assert not Seen(0.0, "hold", ("thumb",)).grasp
    assert not Seen(0.0, "hold", ("index", "palm")).grasp
    assert Seen(0.0, "hold", ("middle", "thumb")).grasp


def test_slip_during_the_rise_squeezes_harder_and_not_before():
    def seen(t):
        p = (0.0, 0.0, 0.0) if t < 2.0 else (0.0, 0.0, -0.01)
        return Seen(t, "hold" if t < 1.9 else "rise", ("index", "thumb"), p_HO=p)

    op, _ = run(seen, until=3.0)
    assert [e for _, e in op.events] == ["start closing", "grasp seen: squeeze", "slip seen: squeeze harder"]
    assert op.amplitude == pytest.approx(1.0 + 0.3 + 0.2)


def test_with_close_each_finger_the_fingers_in_the_air_close_on_after_a_grasp_is_seen():
    """The thumb touches (seen 1.2 s), the fingers play 1.2-2.2 s and close further together until the index
    touches (seen 2.7 s: a grasp); then the middle finger, still in the air, closes on to the cap alone."""
    middle = JOINT_INDEX["middle_mcp"]
    movement = MOVEMENT.copy()
    movement[:, middle] = np.linspace(0.0, 1.0, 11)

    def seen(t):
        return Seen(t, "hold", ("index", "thumb") if t >= 2.5 else ("thumb",) if t >= 1.0 else ())

    each = VisualFeedbackConfig(grasp_s=1.0, close_rate=1.0, close_each_finger=True)
    op, q = run(seen, until=6.0, config=each, movement=movement)
    assert [e for _, e in op.events] == ["start closing", "grasp seen: squeeze"]
    assert op.amplitude == pytest.approx(1.0 + 0.3)  # the squeeze; rule 3 grew each finger on its own
    assert op.finger_amplitudes[0] == pytest.approx(1.3 + 0.5, abs=0.02)  # the index stopped when seen touching
    assert op.finger_amplitudes[1] == pytest.approx(each.max_amplitude)
    assert q[6.0][INDEX] == pytest.approx(1.8, abs=0.02) and q[6.0][middle] == pytest.approx(2.5)  # range-clipped
    # Closing all fingers together (the default) stops every finger once the grasp is seen.
    together, q = run(seen, until=6.0, movement=movement)
    assert together.amplitude == pytest.approx(1.8, abs=0.02)
    assert q[6.0][INDEX] == pytest.approx(q[6.0][middle]) == pytest.approx(1.8, abs=0.02)


def test_it_never_reads_the_future():
    """Two runs that differ only after t = 2 s give the same postures up to 2.2 s (the delay)."""
    _, a = run(lambda t: Seen(t, "hold"), until=3.0)
    _, b = run(lambda t: Seen(t, "hold", ("index", "thumb") if t > 2.0 else ()), until=3.0)
    assert all(np.array_equal(a[t], b[t]) for t in a if t <= 2.2)
    assert not np.array_equal(a[3.0], b[3.0])


def test_without_thumb_first_both_parts_play_together():
    _, q = run(lambda t: Seen(t, "hold"), until=1.0, config=VisualFeedbackConfig(grasp_s=1.0, thumb_first=False))
    assert q[0.7][INDEX] == pytest.approx(q[0.7][THUMB_ROT]) == pytest.approx(0.5, abs=0.02)


def test_the_shipped_config_loads_and_a_delay_below_human_is_refused(tmp_path):
    config = load_config(VisualFeedbackConfig, packaged("operator_visual.yaml"))
    assert config.delay_s >= 0.2
    bad = tmp_path / "op.yaml"
    bad.write_text("delay_s: 0.05\n")
    with pytest.raises(ConfigError, match="delay_s"):
        load_config(VisualFeedbackConfig, bad)


def test_with_hold_open_the_hand_waits_as_our_open_hand_then_plays_the_movement_from_its_first_sample():
    """A glove whose resting index MCP reads 0.4 rad: held open, the hand shows the open posture until the hold
    is seen, then the recorded movement, unchanged from its first sample (flexed)."""
    from synteleop.synthetic_hand import POSTURES

    movement = MOVEMENT.copy()
    movement[:, INDEX] = np.linspace(0.4, 1.0, 11)
    for hold_open in (True, False):
        config = VisualFeedbackConfig(grasp_s=1.0, hold_open=hold_open)
        _, q = run(lambda t: Seen(t, "hold" if t >= 1.0 else "descend"), until=1.3, config=config, movement=movement)
        waiting = np.clip(POSTURES["open"], LOWER, UPPER) if hold_open else movement[0]
        np.testing.assert_array_equal(q[1.19], waiting)  # the hold is seen at 1.2 s
        np.testing.assert_allclose(q[1.2], movement[0], atol=0.02)
        assert q[1.3][THUMB_ROT] == pytest.approx(0.1, abs=0.02)


def test_amplitude_from_the_open_hand_scales_the_resting_flexion_too():
    """An index MCP recorded 0.4 -> 1.0 rad, closed further to amplitude 2 (no contact): from the first sample it
    reaches 0.4 + 2 * 0.6 = 1.6 rad, from our open hand (index MCP 0) 2 * 1.0 = 2.0; at amplitude 1 both play
    the recording; a joint that does not close keeps its recorded path."""
    from synteleop.synthetic_hand import POSTURES

    movement = MOVEMENT.copy()
    movement[:, INDEX] = np.linspace(0.4, 1.0, 11)
    assert POSTURES["open"][INDEX] == 0.0
    playing, ends = {}, {}
    for reference in ("first", "open"):
        config = VisualFeedbackConfig(grasp_s=1.0, close_rate=1.0, max_amplitude=2.0, amplitude_from=reference)
        op, q = run(lambda t: Seen(t, "hold"), until=5.0, config=config, movement=movement)
        assert op.amplitude == 2.0
        np.testing.assert_allclose(q[5.0][THUMB_IP], -0.5)
        playing[reference], ends[reference] = q[3.0][INDEX], q[5.0][INDEX]
    # At 3.0 s the fingers' part (from 2.2 s) is playing at amplitude 1: the same posture from either reference.
    assert playing["first"] == pytest.approx(playing["open"]) and playing["open"] > 0.8
    assert ends == {"first": pytest.approx(1.6), "open": pytest.approx(2.0)}


def test_a_bad_amplitude_reference_is_refused(tmp_path):
    bad = tmp_path / "op.yaml"
    bad.write_text("amplitude_from: middle\n")
    with pytest.raises(ConfigError, match="amplitude_from"):
        load_config(VisualFeedbackConfig, bad)


def test_the_movement_plays_on_after_a_grasp_is_seen():
    """A big object touched by the thumb and a finger's base at once is a grasp seen early; the fingers'
    part still plays to its end (before, it stopped where it was and the squeeze scaled nothing)."""
    op, q = run(lambda t: Seen(t, "hold", ("ring", "thumb") if t >= 0.3 else ()), until=3.0)
    assert op.events[1] == (pytest.approx(0.5), "grasp seen: squeeze")
    assert op.thumb_phase == op.finger_phase == 1.0
    assert q[3.0][INDEX] == pytest.approx(1.3, abs=0.02)  # the recorded 1 rad, squeezed by 0.3
    assert q[1.9][INDEX] < q[2.2][INDEX]  # the fingers began once the thumb's part had played (1.2 s)


def test_the_thumb_part_can_play_slower_than_the_fingers():
    config = VisualFeedbackConfig(grasp_s=1.0, thumb_s=2.0, close_rate=1.0)
    _, q = run(lambda t: Seen(t, "hold", ("thumb",) if t >= 2.2 else ()), until=4.0, config=config)
    assert q[1.2][THUMB_ROT] == pytest.approx(0.5, abs=0.02)  # half the thumb's part in half of thumb_s
    assert q[2.19][INDEX] == 0.0 and q[3.0][INDEX] > 0.5


def test_an_even_pace_plays_the_same_path_at_an_even_speed():
    """A thumb that closes 90 % of the way in the first tenth of its recorded samples: played "even", it is
    half-way along its path at half its part's time, through the same postures."""
    movement = np.zeros((11, 20))
    movement[:, THUMB_ROT] = [0.0, 0.9, 0.91, 0.92, 0.93, 0.94, 0.95, 0.96, 0.97, 0.98, 1.0]
    seen = Seen(0.0, "hold")
    for pace, half in (("recorded", 0.94), ("even", 0.5)):
        op = VisualFeedbackOperator(movement, VisualFeedbackConfig(grasp_s=1.0, thumb_pace=pace), LOWER, UPPER)
        op.observe(seen)
        q = {t: op(t)[THUMB_ROT] for t in (0.2, 0.7)}
        assert q[0.2] == 0.0 and q[0.7] == pytest.approx(half, abs=0.011), pace


def test_a_bad_thumb_pace_is_refused(tmp_path):
    bad = tmp_path / "op.yaml"
    bad.write_text("thumb_pace: fast\n")
    with pytest.raises(ConfigError, match="thumb_pace"):
        load_config(VisualFeedbackConfig, bad)


def test_final_apertures_measure_how_open_each_movement_ends():
    """Thumb tip to index tip of the synthetic hand at the last sample: an open hand ends wider than a pinch, and
    a movement is measured as the operator plays it (re-zeroed to our open hand)."""
    from synteleop.human_grasps import final_apertures
    from synteleop.landmarks import INDEX, THUMB
    from synteleop.synthetic_hand import POSTURES, forward_kinematics

    open_, pinch = POSTURES["open"], POSTURES["pinch"]
    stay = np.repeat(open_[None], 200, axis=0)
    close = np.linspace(open_, pinch, 200)
    apertures = final_apertures(np.stack([[stay, close]]))
    assert apertures.shape == (1, 2)
    tips = forward_kinematics(np.stack([open_, pinch]))
    expected = np.linalg.norm(tips[:, THUMB[-1]] - tips[:, INDEX[-1]], axis=-1)
    np.testing.assert_allclose(apertures[0], expected, atol=1e-12)
    assert apertures[0, 0] > apertures[0, 1] + 0.02
