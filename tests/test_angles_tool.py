"""`synteleop angles` on saved landmarks and on the real video."""

import json

import numpy as np
import pytest

from synteleop import cli
from synteleop.synthetic_hand import forward_kinematics, sample_postures
from synteleop.tracking import TrackResult

from .conftest import require_shared

KEYS = {"frames", "detection_rate", "ms_per_frame_median", "angles_min", "angles_max", "allegro_min",
        "allegro_max", "reconstruction_rmse_rad", "allegro_within_limits", "allegro_unclamped_min",
        "allegro_unclamped_max", "frames_clamped", "frames_clamped_per_joint", "valid_frames"}  # fmt: skip


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _map_before_and_after_the_clamp(q, drake_models_dir):
    """The published map's output for angles q (n, 20): (unclamped, clamped, lower, upper)."""
    from synteleop.allegro_map import AllegroMap, allegro_limits_from_model

    limits = allegro_limits_from_model(str(drake_models_dir))
    allegro_map = AllegroMap.from_yaml(None, limits)
    return allegro_map.unclamped(q), allegro_map(q), limits.lower, limits.upper


def test_angles_on_saved_synthetic_landmarks(tmp_path, capsys, drake_models_dir):
    rng = np.random.default_rng(0)
    q = sample_postures(rng, 40)
    world = forward_kinematics(q)
    world[5] = np.nan  # a frame without a hand
    n = len(world)
    TrackResult(world, np.full_like(world, np.nan), np.isfinite(world).all(axis=(1, 2)), np.full(n, "right"),
                np.ones(n), np.full(n, np.nan), 0, 0, 30.0).save(tmp_path / "lm.npz")  # fmt: skip
    assert cli.main(["angles", str(tmp_path / "lm.npz"), "--json", "--plot", str(tmp_path / "a.png")]) == 0
    s = _last_json(capsys)
    assert KEYS <= set(s)
    assert s["frames"] == 40 and s["detection_rate"] == pytest.approx(39 / 40)
    good = np.delete(q, 5, axis=0)
    assert s["angles_max"]["index_pip"] == pytest.approx(good[:, 5].max())
    # The map's own output before its clamp, and the frames the clamp changed, from the ground-truth angles.
    raw, clamped, lower, upper = _map_before_and_after_the_clamp(good, drake_models_dir)
    outside = (raw < lower) | (raw > upper)
    assert s["valid_frames"] == 39
    assert s["frames_clamped"] == int(outside.any(axis=1).sum())
    assert 0 < s["frames_clamped"] < 39  # random postures: some frames inside the limits, some not
    assert s["frames_clamped_per_joint"] == {f"joint_{j}": int(c) for j, c in enumerate(outside.sum(axis=0)) if c}
    assert s["allegro_within_limits"] is False
    for j in range(16):
        name = f"joint_{j}"
        assert s["allegro_unclamped_min"][name] == pytest.approx(raw[:, j].min(), abs=1e-9)
        assert s["allegro_unclamped_max"][name] == pytest.approx(raw[:, j].max(), abs=1e-9)
        assert s["allegro_min"][name] == pytest.approx(clamped[:, j].min(), abs=1e-9)
        assert s["allegro_max"][name] == pytest.approx(clamped[:, j].max(), abs=1e-9)
    rmse = [s["reconstruction_rmse_rad"][k] for k in ("1", "2", "3", "4")]
    assert all(np.isfinite(rmse))
    assert (tmp_path / "a.png").stat().st_size > 20_000


def test_angles_missing_input_is_a_clear_error(capsys, drake_models_dir):
    assert cli.main(["angles", "/nonexistent/video.mp4"]) == 2
    assert "no such video" in capsys.readouterr().err


@pytest.mark.slow
def test_angles_on_the_real_video(tmp_path, capsys, drake_models_dir):
    video = require_shared("media/human_hand_video.mp4")
    lm = tmp_path / "video.npz"
    assert cli.main(["angles", str(video), "--json", "--save-landmarks", str(lm)]) == 0
    s = _last_json(capsys)
    assert s["frames"] == 621
    assert s["detection_rate"] >= 0.99
    # Before its clamp the published map leaves the model's limits in most frames (measured: 580 of 621, mostly
    # the thumb rotation's floor 0 below its 0.263 rad lower limit and the thumb ABD below -0.105 rad); the
    # summary reports that rather than the clamp's tautology.
    assert s["allegro_within_limits"] is False
    assert 0.5 * s["valid_frames"] < s["frames_clamped"] <= s["valid_frames"]
    assert {"joint_12", "joint_13"} <= set(s["frames_clamped_per_joint"])
    assert s["allegro_unclamped_min"]["joint_12"] == pytest.approx(0.0, abs=1e-12)  # the formula's floor
    assert s["allegro_min"]["joint_12"] > 0.2  # the model's lower limit
    # A right hand in an ordinary (non-mirrored) video: flexion comes out positive.
    assert s["angles_max"]["index_pip"] > 1.0 and s["angles_min"]["index_pip"] > -0.5
    track = TrackResult.load(lm)
    assert set(track.handedness[track.detected]) == {"right"}
    # Saved landmarks give the same angles as the live run.
    assert cli.main(["angles", str(lm), "--json"]) == 0
    again = _last_json(capsys)
    assert again["angles_max"] == s["angles_max"]
