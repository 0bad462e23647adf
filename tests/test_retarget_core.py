"""The retargeting service's logic: filter lag, rate limit, tracking loss, pause, modes, determinism."""

import numpy as np
import pytest

from synteleop.allegro_map import AllegroMap, allegro_limits_from_model, load_map_rules
from synteleop.filters import OneEuroFilter, rate_limit
from synteleop.retarget_core import LandmarksSample, RetargetConfig, RetargetCore
from synteleop.synergies import SynergyBasis, default_basis
from synteleop.synthetic_hand import POSTURES, forward_kinematics

FPS = 30.0


@pytest.fixture(scope="module")
def limits(drake_models_dir):
    return allegro_limits_from_model()


def sample(t, posture="power", tracking=True, world=None):
    w = forward_kinematics(POSTURES[posture]) if world is None else world
    return LandmarksSample(t, tracking, w, np.zeros((21, 3)), 0, 0, "right")


def run(core, postures_or_samples):
    return [core.step(s) for s in postures_or_samples]


def test_one_euro_rest_lag_is_under_one_frame():
    f = OneEuroFilter(min_cutoff_hz=5.0, beta=0.0)
    assert f.rest_lag_samples(1 / FPS) < 1.0
    # A slow ramp lags by about that many samples.
    t = np.arange(300) / FPS
    out = np.array([f(np.array([0.1 * ti]), ti)[0] for ti in t])
    lag_frames = (0.1 * t[-1] - out[-1]) / (0.1 / FPS)
    assert lag_frames == pytest.approx(f.rest_lag_samples(1 / FPS), rel=0.05)


def test_one_euro_follows_fast_motion_with_less_lag():
    slow, fast = OneEuroFilter(5.0, beta=0.0), OneEuroFilter(5.0, beta=2.0)
    t = np.arange(10) / FPS
    step = [np.array([0.0])] + [np.array([1.0])] * 9
    a = [slow(x, ti)[0] for x, ti in zip(step, t, strict=True)]
    b = [fast(x, ti)[0] for x, ti in zip(step, t, strict=True)]
    assert b[2] > a[2]


def test_rate_limit_bounds_each_element():
    out = rate_limit(np.zeros(3), np.array([1.0, -1.0, 0.01]), 0.1)
    np.testing.assert_allclose(out, [0.1, -0.1, 0.01])


def test_tracks_a_posture_within_limits(limits):
    core = RetargetCore(RetargetConfig(), default_basis(), limits)
    outs = run(core, [sample(i / FPS) for i in range(60)])
    target = core.allegro_map(POSTURES["power"])
    np.testing.assert_allclose(outs[-1].command, target, atol=1e-3)
    assert all(o.state == "tracking" for o in outs)
    cmds = np.array([o.command for o in outs])
    assert np.all(cmds >= limits.lower) and np.all(cmds <= limits.upper)


def test_rate_limit_holds_between_frames(limits):
    config = RetargetConfig(max_rate_rad_s=3.0)
    core = RetargetCore(config, default_basis(), limits)
    outs = run(core, [sample(i / FPS, "fist") for i in range(30)])
    steps = np.abs(np.diff([o.command for o in outs], axis=0))
    assert steps.max() <= 3.0 / FPS + 1e-12


@pytest.mark.parametrize("lost_s", [1.0, 10.0])
def test_tracking_loss_holds_then_eases_to_open_without_jumps(limits, lost_s):
    config = RetargetConfig(hold_s=1.0, ease_rate_rad_s=0.5)
    core = RetargetCore(config, default_basis(), limits)
    n_track = 60
    samples = [sample(i / FPS, "fist") for i in range(n_track)]
    n_lost = int(lost_s * FPS)
    samples += [sample((n_track + i) / FPS, tracking=False) for i in range(n_lost)]
    samples += [sample((n_track + n_lost + i) / FPS, "fist") for i in range(30)]
    outs = run(core, samples)
    cmds = np.array([o.command for o in outs])
    assert np.abs(np.diff(cmds, axis=0)).max() <= config.max_rate_rad_s / FPS + 1e-12
    fist = cmds[n_track - 1]
    lost = outs[n_track : n_track + n_lost]
    # Held for hold_s, then easing towards the open hand at ease_rate.
    holding = [o for o in lost if o.state == "holding"]
    assert len(holding) == pytest.approx(config.hold_s * FPS, abs=1)
    for o in holding:
        np.testing.assert_array_equal(o.command, fist)
    if lost_s > 5:
        np.testing.assert_allclose(lost[-1].command, core.open_command, atol=1e-9)
    easing_steps = np.abs(np.diff([o.command for o in lost], axis=0)).max()
    assert easing_steps <= config.ease_rate_rad_s / FPS + 1e-12
    print(f"tracking lost {lost_s:g} s: held {len(holding)} frames; largest target step "
          f"{np.abs(np.diff(cmds, axis=0)).max():.4f} rad/frame (rate limit {config.max_rate_rad_s / FPS:.4f}), "
          f"while easing {easing_steps:.4f} (limit {config.ease_rate_rad_s / FPS:.4f})")  # fmt: skip
    assert outs[-1].state == "tracking"


def test_invalid_landmarks_count_as_lost(limits):
    core = RetargetCore(RetargetConfig(), default_basis(), limits)
    bad = forward_kinematics(POSTURES["open"])
    bad[3] = np.nan
    out = core.step(sample(0.0, world=bad))
    assert out.angles is None and out.state == "holding"
    assert np.isfinite(out.command).all()


def test_pause_holds_and_modes_change_projection(limits):
    core = RetargetCore(RetargetConfig(), default_basis(), limits)
    run(core, [sample(i / FPS, "fist") for i in range(30)])
    core.paused = True
    held = core.last_command.copy()
    out = core.step(sample(1.1, "open"))
    assert out.state == "paused"
    np.testing.assert_array_equal(out.command, held)
    core.paused = False
    core.set_projection(2, "linear")
    out = core.step(sample(1.2, "open"))
    assert out.coefficients.shape == (2,)
    with pytest.raises(ValueError):
        core.set_retargeter("telepathy")


def test_the_sequenced_map_through_k_synergies_is_its_refit_for_them(limits):
    """At k = 2 (packaged basis, linear projection) the sequenced map is the one refitted on 2-synergy angles:
    a power grasp's thumb turns into opposition, where the all-DOF stages leave it tucked; the open hand's
    command is the open posture through the projection and the refit. Other requests and projections keep
    the map they name."""
    core = RetargetCore(RetargetConfig(k=2, map_file="sequenced"), default_basis(), limits)
    assert core.map_file_in_use == "allegro_map_sequenced_k2.yaml" and core.map_variant == "sequenced"
    power = core.projector.reconstruct(POSTURES["power"])
    all_dof = AllegroMap(load_map_rules("sequenced"), limits)
    assert core.allegro_map(power)[13] > 1.0 > 0.1 > all_dof(power)[13]  # joint_13, the thumb's abduction
    opened = core.allegro_map(core.projector.reconstruct(POSTURES["open"]))
    np.testing.assert_array_equal(core.open_command, opened)
    assert np.all(core.open_command[13:] == 0.0)
    for k, mode, expected in ((0, "linear", "sequenced"), (4, "linear", "allegro_map_sequenced_k4.yaml"),
                              (5, "linear", "sequenced"), (2, "centred", "sequenced")):  # fmt: skip
        core.set_projection(k, mode)
        assert core.map_file_in_use == expected, (k, mode)
    core.set_projection(2, "linear")
    core.set_map("calibrated")
    assert core.map_file_in_use == "calibrated"
    other = default_basis().to_dict()
    other["V"] = (-np.asarray(other["V"])).tolist()
    foreign = RetargetCore(RetargetConfig(k=2, map_file="sequenced"), SynergyBasis.from_dict(other), limits)
    assert foreign.map_file_in_use == "sequenced"


def test_same_inputs_give_bit_identical_outputs(limits):
    rng = np.random.default_rng(0)
    samples = [sample(i / FPS, world=forward_kinematics(POSTURES["pinch"]) + rng.normal(0, 0.002, (21, 3)))
               for i in range(50)]  # fmt: skip
    a = [o.command for o in run(RetargetCore(RetargetConfig(k=2), default_basis(), limits), samples)]
    b = [o.command for o in run(RetargetCore(RetargetConfig(k=2), default_basis(), limits), samples)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("name", ["vector", "dexpilot"])
def test_optimisation_retargeters_run_inside_the_service(limits, name):
    core = RetargetCore(RetargetConfig(retargeter=name), default_basis(), limits)
    outs = run(core, [sample(i / FPS, "fist" if i < 30 else "pinch") for i in range(60)])
    cmds = np.array([o.command for o in outs])
    assert np.isfinite(cmds).all() and np.all(cmds >= limits.lower) and np.all(cmds <= limits.upper)
    assert np.ptp(cmds[:, 5]) > 0.2  # the middle finger's MCP follows fist -> pinch
    direct = RetargetCore(RetargetConfig(), default_basis(), limits)
    direct_cmds = np.array([o.command for o in run(direct, [sample(i / FPS, "fist") for i in range(30)])])
    assert not np.allclose(cmds[29], direct_cmds[-1], atol=1e-3)  # a different retargeter, a different posture
    core.set_projection(2, "linear")  # 2 synergies of the Allegro basis
    out = core.step(sample(2.1, "open"))
    assert out.state == "tracking" and out.coefficients.shape == (2,)
    core.set_retargeter("direct")
    assert core.step(sample(2.2, "open")).coefficients.shape == (2,)
