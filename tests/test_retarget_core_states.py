"""retarget_core.py: configuration, the first sample, time stamps, hold/ease timing, image landmarks, outputs.

The direct-map tests use fixed limits (the Allegro model's values, rounded as in its SDF), so they need no
Drake model; the vector-retargeter tests read the model from ../shared (skipped with a message without it).
"""

import math

import numpy as np
import pytest

from synteleop.allegro_map import AllegroLimits, load_map_rules
from synteleop.hand_angles import landmarks_to_angles
from synteleop.landmarks import mirror_x
from synteleop.retarget_core import LandmarksSample, RetargetConfig, RetargetCore
from synteleop.synergies import default_basis
from synteleop.synthetic_hand import POSTURES, forward_kinematics

LIMITS = AllegroLimits(
    np.array([-0.47, -0.196, -0.174, -0.227] * 3 + [0.263, -0.105, -0.189, -0.162]),
    np.array([0.47, 1.61, 1.709, 1.618] * 3 + [1.396, 1.163, 1.644, 1.719]),
)
W, H = 1280, 720


def world(posture):
    return forward_kinematics(POSTURES[posture])


def sample(t, posture="fist", tracking=True, *, w=None, image=None, width=0, height=0, handedness="right"):
    points = world(posture) if w is None else w
    img = np.zeros((21, 3)) if image is None else image
    return LandmarksSample(t, tracking, points, img, width, height, handedness)


def core(**config):
    return RetargetCore(RetargetConfig(**config), default_basis(), LIMITS)


def biggest_step(a, b):
    return float(np.max(np.abs(np.asarray(b) - np.asarray(a))))


# Configuration ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "config, message",
    [
        (dict(projection="sideways"), "projection must be one of ('linear', 'centred')"),
        (dict(landmarks="screen"), "landmarks must be 'world' or 'image'"),
        (dict(open_posture="wave"), "open_posture must be one of ['fist', 'open', 'peace', 'pinch', 'power',"),
        (
            dict(retargeter="telepathy"),
            "retargeter 'telepathy' is not available; use one of ('direct', 'vector', 'dexpilot')",
        ),
    ],
)
def test_bad_settings_are_named(config, message):
    with pytest.raises(ValueError) as exc:
        core(**config)
    assert str(exc.value).startswith(message), str(exc.value)


def test_both_landmark_kinds_are_accepted():
    assert core(landmarks="world").config.landmarks == "world"
    assert core(landmarks="image").config.landmarks == "image"


def test_the_filter_gets_the_configured_settings():
    c = core(filter_min_cutoff_hz=3.5, filter_beta=0.25, filter_d_cutoff_hz=2.5)
    assert (c.filter.min_cutoff, c.filter.beta, c.filter.d_cutoff) == (3.5, 0.25, 2.5)


def test_the_map_file_and_the_open_posture_are_honoured():
    c = core(map_file="allegro_map_dip_coupled.yaml", open_posture="power")
    assert c.allegro_map.rules == load_map_rules("allegro_map_dip_coupled.yaml")
    np.testing.assert_array_equal(c.open_command, c.allegro_map(POSTURES["power"]))
    np.testing.assert_array_equal(c.last_command, c.open_command)
    assert c.last_command is not c.open_command
    c.set_map(None)
    assert c.allegro_map.rules == load_map_rules(None)
    c.set_map("allegro_map_dip_coupled.yaml")
    assert c.allegro_map.rules["joint_3"].source == "index_pip"


def test_projection_settings_and_mode_changes():
    c = core(k=3, projection="centred")
    assert (c.projector.k, c.projector.mode) == (3, "centred")
    c.set_projection(2, "linear")
    assert (c.projector.k, c.projector.mode) == (2, "linear")
    c.set_projection(np.int64(1), "centred")
    assert (c.projector.k, c.projector.mode) == (1, "centred")
    assert c.paused is False


# The first sample, time stamps ------------------------------------------------------------------------------


def test_the_first_sample_does_not_move_the_command():
    c = core()
    out = c.step(sample(5.0, "fist"))
    assert out.state == "tracking"
    np.testing.assert_array_equal(out.command, c.open_command)
    np.testing.assert_array_equal(out.angles, landmarks_to_angles(world("fist")))
    # The next sample moves it by at most max_rate * dt.
    out2 = c.step(sample(5.1, "fist"))
    assert 0 < biggest_step(out.command, out2.command) <= 8.0 * 0.1 + 1e-12


def test_a_sample_stamped_earlier_does_not_move_and_does_not_rewind_the_clock():
    c = core(max_rate_rad_s=1.0)
    t = [1.0 + i / 32 for i in range(10)]  # exact binary times
    outs = [c.step(sample(ti, "fist")) for ti in t]
    late = c.step(sample(0.5, "fist"))
    np.testing.assert_array_equal(late.command, outs[-1].command)
    # The next sample, 1/32 s after the last in-order one: a step of max_rate * (1/32) at most, and the
    # command is far from the fist, so the rate limit is what bounds it.
    nxt = c.step(sample(t[-1] + 1 / 32, "fist"))
    assert biggest_step(late.command, nxt.command) == pytest.approx(1.0 / 32, rel=1e-9)


def test_outputs_while_tracking():
    c = core(k=2)
    for i in range(3):
        out = c.step(sample(i / 30, "pinch"))
    angles = landmarks_to_angles(world("pinch"))
    np.testing.assert_array_equal(out.angles, angles)
    np.testing.assert_array_equal(out.coefficients, c.projector.coefficients(angles))
    assert out.residual == float(np.linalg.norm(angles - c.projector.reconstruct(angles)))
    assert out.residual > 0.05
    assert out.coefficients.shape == (2,)
    # All DOF: no residual and no coefficients.
    full = core().step(sample(0.0, "pinch"))
    assert full.residual == 0.0 and full.coefficients.shape == (0,)
    # The output command is a copy.
    out.command[:] = 99.0
    assert np.all(c.last_command < 2.0)


def test_pause_reports_the_measured_angles():
    c = core()
    c.step(sample(0.0, "fist"))
    c.paused = True
    out = c.step(sample(0.1, "pinch"))
    assert out.state == "paused" and out.coefficients is None and math.isnan(out.residual)
    np.testing.assert_array_equal(out.angles, landmarks_to_angles(world("pinch")))
    assert c.step(sample(0.2, tracking=False)).angles is None


# Tracking loss -----------------------------------------------------------------------------------------------


def test_hold_lasts_exactly_hold_s_then_eases():
    c = core(hold_s=0.5)
    for i in range(8):
        c.step(sample(i / 8, "fist"))
    held = c.last_command.copy()
    states = [c.step(sample(1.0 + i / 8, tracking=False)) for i in range(6)]  # lost at t = 1.0
    assert [o.state for o in states] == ["holding"] * 4 + ["easing"] * 2  # t - 1.0 = 0.5 is no longer held
    for o in states:
        assert o.angles is None and o.coefficients is None and math.isnan(o.residual)
    for o in states[:4]:
        np.testing.assert_array_equal(o.command, held)
    assert biggest_step(held, states[4].command) > 0


@pytest.mark.parametrize("ease, max_rate, expected", [(0.5, 8.0, 0.5), (5.0, 2.0, 2.0)])
def test_easing_moves_at_the_lesser_of_the_two_rates(ease, max_rate, expected):
    c = core(hold_s=0.0, ease_rate_rad_s=ease, max_rate_rad_s=max_rate)
    for i in range(64):
        c.step(sample(i / 32, "fist"))
    before = c.last_command.copy()
    dt = 1 / 32
    # hold_s = 0: easing from the first lost sample, 1/32 s after the last tracked one.
    first = c.step(sample(2.0, tracking=False))
    assert first.state == "easing"
    assert biggest_step(before, first.command) == pytest.approx(expected * dt, rel=1e-9)
    second = c.step(sample(2.0 + dt, tracking=False))
    assert biggest_step(first.command, second.command) == pytest.approx(expected * dt, rel=1e-9)


def test_regaining_tracking_restarts_the_filter_from_the_held_command_and_rearms_the_hold():
    c = core(hold_s=0.25)
    t = 0.0
    for _ in range(20):
        c.step(sample(t, "fist"))
        t += 1 / 16
    for _ in range(6):  # lost long enough to ease a little
        c.step(sample(t, tracking=False))
        t += 1 / 16
    last = c.last_command.copy()
    back = c.step(sample(t, "pinch"))
    assert back.state == "tracking"
    np.testing.assert_array_equal(back.command, last)  # the filter restarts from the command it was at
    t += 1 / 16
    assert biggest_step(last, c.step(sample(t, "pinch")).command) > 0
    # A second loss is held for hold_s again, from its own start.
    t += 1 / 16
    states = [c.step(sample(t + i / 16, tracking=False)).state for i in range(6)]
    assert states == ["holding"] * 4 + ["easing"] * 2


def test_invalid_landmarks_hold_then_ease_like_a_loss():
    c = core(hold_s=0.125)
    for i in range(10):
        c.step(sample(i / 16, "fist"))
    bad = world("open")
    bad[9] = bad[0]
    states = [c.step(sample(1.0 + i / 16, w=bad)).state for i in range(4)]
    assert states == ["holding", "holding", "easing", "easing"]


# Image landmarks --------------------------------------------------------------------------------------------


def test_image_landmarks_are_scaled_and_world_ones_ignored():
    pts = world("peace")
    image = pts / np.array([W, H, W])  # image_to_metric(image) == pts
    no_world = np.full((21, 3), np.nan)
    c = core(landmarks="image")
    out = c.step(sample(0.0, w=no_world, image=image, width=W, height=H))
    assert out.state == "tracking"
    np.testing.assert_allclose(out.angles, landmarks_to_angles(pts), atol=1e-9)
    # The same sample read as world landmarks is a loss.
    assert core().step(sample(0.0, w=no_world, image=image, width=W, height=H)).state == "holding"


@pytest.mark.parametrize("width, height", [(0, H), (W, 0), (-1, H), (W, -5), (0, 0)])
def test_image_landmarks_without_an_image_size_are_a_loss(width, height):
    image = world("peace") / np.array([W, H, W])
    out = core(landmarks="image").step(sample(0.0, image=image, width=width, height=height))
    assert out.state == "holding" and out.angles is None


def test_a_one_pixel_image_is_still_an_image_size():
    pts = world("peace")
    out = core(landmarks="image").step(sample(0.0, w=np.full((21, 3), np.nan), image=pts, width=1, height=1))
    assert out.state == "tracking"
    np.testing.assert_allclose(out.angles, landmarks_to_angles(pts), atol=1e-12)


def test_unknown_handedness_is_read_as_right():
    pts = world("peace")
    a = core().step(sample(0.0, w=pts, handedness=""))
    np.testing.assert_array_equal(a.angles, landmarks_to_angles(pts, "right"))
    left = core().step(sample(0.0, w=mirror_x(pts), handedness="left"))
    np.testing.assert_allclose(left.angles, a.angles, atol=1e-12)


# The vector retargeters ---------------------------------------------------------------------------------------


@pytest.fixture
def models(drake_models_dir):
    return str(drake_models_dir)


def vcore(models, **config):
    return RetargetCore(RetargetConfig(retargeter="vector", drake_models=models, **config), default_basis(), LIMITS)


def test_vector_outputs_all_dof(models):
    c = vcore(models)
    outs = [c.step(sample(i / 30, "fist")) for i in range(4)]
    assert outs[-1].state == "tracking"
    assert outs[-1].coefficients.shape == (0,) and outs[-1].coefficients.dtype == np.float64
    assert outs[-1].residual == 0.0
    np.testing.assert_array_equal(outs[-1].angles, landmarks_to_angles(world("fist")))


def test_vector_reads_the_hand_chains_once_from_the_configured_models(models, monkeypatch):
    import synteleop.vector_retarget as vr

    calls = []
    real = vr.read_allegro_chains

    def counting(models_dir=None):
        calls.append(models_dir)
        return real(models_dir)

    monkeypatch.setattr(vr, "read_allegro_chains", counting)
    c = vcore(models)
    c.set_projection(2, "linear")
    c.set_retargeter("dexpilot")
    assert calls == [models]
    assert c.step(sample(0.0, "fist")).coefficients.shape == (2,)


def test_switching_to_a_vector_retargeter_records_it(models):
    c = core(drake_models=models)
    c.set_retargeter("dexpilot")
    assert c.config.retargeter == "dexpilot"
    c.set_projection(1, "linear")  # rebuilds the dexpilot retargeter with 1 synergy
    assert c.step(sample(0.0, "fist")).coefficients.shape == (1,)
    c.set_retargeter("direct")
    assert c.config.retargeter == "direct"
    assert c.step(sample(0.1, "fist")).residual > 0


def test_vector_config_file_is_the_one_loaded(models, tmp_path):
    path = tmp_path / "v.yaml"
    path.write_text("method: vector\nscaling: -1.0\n")
    with pytest.raises(ValueError, match="scaling must be positive"):
        vcore(models, vector_config_file=str(path))


def test_vector_and_dexpilot_are_different_retargeters(models):
    def settle(name):
        c = RetargetCore(RetargetConfig(retargeter=name, drake_models=models), default_basis(), LIMITS)
        return [c.step(sample(i / 30, "pinch")).command for i in range(20)][-1]

    assert biggest_step(settle("vector"), settle("dexpilot")) > 1e-3


def test_vector_handedness(models):
    pts = world("pinch")

    def run(points, handedness):
        c = vcore(models)
        return [c.step(sample(i / 30, w=points, handedness=handedness)).command for i in range(6)][-1]

    right = run(pts, "right")
    np.testing.assert_array_equal(run(pts, ""), right)
    np.testing.assert_allclose(run(mirror_x(pts), "left"), right, atol=1e-9)


def test_rejected_landmarks_are_counted_one_each_and_lost_frames_are_not():
    c = core()
    assert c.landmarks_rejected == 0
    collinear = world("fist").copy()
    collinear[5] = collinear[0] + 0.5 * (collinear[9] - collinear[0])  # index MCP on the wrist-middle MCP line
    frames = [sample(0.0), sample(1 / 30, w=collinear), sample(2 / 30, w=np.full((21, 3), np.nan)),
              sample(3 / 30, tracking=False), sample(4 / 30), sample(5 / 30, w=collinear)]  # fmt: skip
    counts = []
    for frame in frames:
        c.step(frame)
        counts.append(c.landmarks_rejected)
    assert counts == [0, 1, 2, 2, 2, 3]


def test_vector_rejections_are_counted_one_each(models):
    image = world("pinch") / np.array([W, H, W])
    c = vcore(models, landmarks="image")
    c.step(sample(0.0, "pinch", image=image, width=W, height=H))
    for i in range(1, 4):
        c.step(sample(i / 16, w=np.full((21, 3), np.nan), image=image, width=W, height=H))
        assert c.landmarks_rejected == i


def test_vector_rejecting_the_world_landmarks_is_a_loss(models):
    # Image landmarks give angles, but the vector retargeter solves on the world ones: NaN there is a loss.
    image = world("pinch") / np.array([W, H, W])
    nan_world = np.full((21, 3), np.nan)
    c = vcore(models, landmarks="image", hold_s=0.0625)
    for i in range(4):
        c.step(sample(i / 16, "pinch", image=image, width=W, height=H))
    before = c.last_command.copy()
    outs = [c.step(sample(0.25 + i / 16, w=nan_world, image=image, width=W, height=H)) for i in range(3)]
    assert [o.state for o in outs] == ["holding", "easing", "easing"]
    assert outs[0].angles is None
    np.testing.assert_array_equal(outs[0].command, before)
    assert 0 < biggest_step(outs[1].command, outs[2].command) <= 0.5 / 16 + 1e-12


def test_a_rejected_mode_request_changes_nothing(models):
    """TELEOP_MODE is applied all or nothing: a bad k after a valid retargeter and map leaves every setting."""
    from synteleop.processes.retarget import apply_mode
    from synteleop_lcm import teleop_mode_t

    c = core(drake_models=models, k=2)
    before = (c.config.retargeter, c.map_variant, c.projector.k, c.projector.mode, c.paused)
    bad = teleop_mode_t()
    bad.k, bad.projection, bad.retargeter, bad.map_variant, bad.pause = (
        99,
        teleop_mode_t.UNCHANGED,
        "vector",
        "calibrated",
        1,
    )
    with pytest.raises(ValueError):
        apply_mode(c, bad)
    assert (c.config.retargeter, c.map_variant, c.projector.k, c.projector.mode, c.paused) == before
    assert c.step(sample(0.0, "fist")).state == "tracking"  # the direct retargeter still runs
    bad.k, bad.pause = 1, 7  # a bad pause value, everything else valid
    with pytest.raises(ValueError, match="pause"):
        apply_mode(c, bad)
    assert (c.config.retargeter, c.map_variant, c.projector.k, c.paused) == before[:3] + (before[4],)
    bad.pause = 1
    apply_mode(c, bad)
    assert (c.config.retargeter, c.map_variant, c.projector.k, c.paused) == ("vector", "calibrated", 1, True)


def test_the_reported_basis_is_the_one_the_coefficients_belong_to(models):
    """SYNERGY_STATE's basis_id: the human basis for the direct map, the Allegro basis for vector/dexpilot."""
    from synteleop.vector_retarget import load_allegro_basis

    c = core(drake_models=models, k=2)
    assert c.basis_id == default_basis().basis_id
    c.set_retargeter("vector")
    assert c.basis_id == load_allegro_basis().basis_id != default_basis().basis_id
    c.set_projection(0, "linear")
    assert c.basis_id == ""  # all DOF: no coefficients, no basis
    c.set_retargeter("direct")
    assert c.basis_id == default_basis().basis_id


# Files: read once, and never on a mode change once preloaded ---------------------------------------------------


def _forbid_file_reads(monkeypatch):
    """Make every file reader of the core raise, so a mode change that reads a file fails."""
    from synteleop import retarget_core, vector_retarget

    def refuse(*_args, **_kwargs):
        raise AssertionError("a file was read on a mode change")

    monkeypatch.setattr(retarget_core, "load_map_rules", refuse)
    monkeypatch.setattr(vector_retarget, "load_retarget_config", refuse)
    monkeypatch.setattr(vector_retarget, "read_allegro_chains", refuse)


def _switch_through_every_mode(c):
    changes = (lambda: c.set_map("calibrated"), lambda: c.set_retargeter("vector"), lambda: c.set_projection(2, "linear"),
               lambda: c.set_retargeter("dexpilot"), lambda: c.set_map(None), lambda: c.set_retargeter("direct"))  # fmt: skip
    for i, change in enumerate(changes):
        change()
        c.step(sample(i / 30, "pinch"))


def test_a_preloaded_core_reads_no_file_on_a_mode_change(models, monkeypatch):
    from synteleop.retarget_core import RetargetFiles

    config = RetargetConfig(drake_models=models)
    c = RetargetCore(config, default_basis(), LIMITS, RetargetFiles(config).preload())
    _forbid_file_reads(monkeypatch)
    _switch_through_every_mode(c)
    assert (c.config.retargeter, c.map_variant, c.projector.k) == ("direct", "published", 2)


def test_without_preloading_a_mode_change_reads_its_file(models, monkeypatch):
    c = RetargetCore(RetargetConfig(drake_models=models), default_basis(), LIMITS)
    _forbid_file_reads(monkeypatch)
    with pytest.raises(AssertionError, match="a file was read"):
        c.set_map("calibrated")


def test_preloading_changes_no_command(models):
    from synteleop.retarget_core import RetargetFiles

    def commands(files):
        config = RetargetConfig(drake_models=models)
        c = RetargetCore(config, default_basis(), LIMITS, files(config))
        out = []
        for i, retargeter in enumerate(("direct", "vector", "dexpilot", "direct")):
            c.set_retargeter(retargeter)
            out += [c.step(sample((8 * i + j) / 30, "pinch")).command for j in range(8)]
        return np.array(out)

    assert np.array_equal(commands(lambda config: RetargetFiles(config).preload()), commands(lambda config: None))
