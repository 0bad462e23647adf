"""The wrist's pose from one camera: the hand frame, the solve, the gate and filter, the intrinsics YAML, the real
video and `synteleop wrist`.

The synthetic camera is synthetic_sequence's (tools/wrist_tool.py): a 640x480 pinhole at fx = fy = 600 px, the
wrist at 0.45-0.75 m, 1.5 px white noise on the image points and 2 mm on the world landmarks.
"""

import json

import numpy as np
import pytest

from synteleop import cli
from synteleop.camera import (
    CameraIntrinsics,
    WristPoseConfig,
    WristPoseEstimator,
    default_intrinsics,
    load_intrinsics,
    save_intrinsics,
    solve_hand_pose,
)
from synteleop.config import ConfigError
from synteleop.hand_pose import (
    FilterParams,
    PoseFilter,
    exp_rotation,
    hand_frame,
    rotation_angle,
    rotvec,
)
from synteleop.synthetic_hand import forward_kinematics, random_rotations, sample_postures
from synteleop.tools.wrist_tool import synthetic_sequence
from synteleop.tracking import TrackResult

from .conftest import require_shared

INTR = CameraIntrinsics(640, 480, 600.0, 600.0, 320.0, 240.0, [])
# Real video: largest allowed change between consecutive valid frames of the filtered pose.
REAL_MAX_STEP_M, REAL_MAX_STEP_DEG = 0.1, 30.0
REAL_FRAMES = 300


def test_hand_frame_of_the_synthetic_hand_is_its_rotation():
    rng = np.random.default_rng(0)
    R = random_rotations(rng, 50)
    points = forward_kinematics(sample_postures(rng, 50), rotation=R, translation=rng.normal(size=(50, 3)))
    assert np.abs(hand_frame(points) - R).max() < 1e-12
    assert rotation_angle(R, R).max() < 1e-6
    w = np.array([0.3, -1.2, 2.0])
    assert np.allclose(rotvec(exp_rotation(w)), w) and np.allclose(rotvec(exp_rotation(np.array([np.pi, 0, 0]))),
                                                                   [np.pi, 0, 0])  # fmt: skip
    assert rotation_angle(np.eye(3), exp_rotation(w)) == pytest.approx(np.linalg.norm(w))


def test_noise_free_solve_is_exact():
    seq = synthetic_sequence(np.random.default_rng(1), INTR, frames=5, pixel_noise_px=0.0, world_noise_m=0.0)
    for i in range(5):
        R, p, rms = solve_hand_pose(seq["world"][i], seq["image"][i], INTR)
        assert np.abs(p - seq["p_CH"][i]).max() < 1e-6 and rotation_angle(R, seq["R_CH"][i]) < 1e-6 and rms < 1e-4


def _run(seq, estimator=None, config=None):
    est = estimator or WristPoseEstimator(INTR, config)
    return est, [est.update(t, w, im) for t, w, im in zip(seq["t_s"], seq["world"], seq["image"], strict=True)]


def test_synthetic_camera_meets_the_issue_goals():
    """Median position error <= 1 cm and orientation error <= 5 degrees over 12 noisy sequences (after 10 frames)."""
    rng = np.random.default_rng(2)
    position, orientation = [], []
    for _ in range(12):
        seq = synthetic_sequence(rng, INTR, frames=60)
        est, out = _run(seq)
        assert est.num_rejected == 0, est.rejected_by_reason
        for k in range(10, 60):
            position.append(np.linalg.norm(out[k].p_CH - seq["p_CH"][k]))
            orientation.append(np.degrees(rotation_angle(out[k].R_CH, seq["R_CH"][k])))
    assert np.median(position) <= 0.01, np.median(position)
    assert np.median(orientation) <= 5.0, np.median(orientation)


def test_injected_faults_are_rejected_and_counted():
    rng = np.random.default_rng(3)
    seq = synthetic_sequence(rng, INTR, frames=40)
    world, image = seq["world"].copy(), seq["image"].copy()
    expected = {}

    def inject(k, reason, w=None, im=None):
        world[k] = world[k] if w is None else w
        image[k] = image[k] if im is None else im
        expected[k] = reason

    # A mirror flip: the hand turned 180 degrees about its own y axis (back of the hand to the camera), one frame.
    flip = forward_kinematics(np.zeros(20), rotation=seq["R_CH"][12] @ np.diag([-1.0, 1, -1]),
                              translation=seq["p_CH"][12])  # fmt: skip
    inject(12, "mirror_flip", flip - flip.mean(axis=0), _project(flip))
    # A jump: the wrist 30 cm to the side for one frame.
    moved = _camera_points(seq, 18) + [0.3, 0.0, 0.0]
    inject(18, "jump", moved - moved.mean(axis=0), _project(moved))
    # Degenerate palms: world landmarks on a line; image landmarks on a line.
    inject(24, "degenerate_palm", w=np.outer(np.linspace(-0.1, 0.1, 21), [0.0, 1.0, 0.0]))
    inject(26, "degenerate_palm", im=np.column_stack([np.linspace(0.4, 0.6, 21), np.full(21, 0.5), np.zeros(21)]))
    # NaN: all (no hand), or one landmark (cannot be solved); both rejections, neither an exception.
    inject(30, "no_hand", w=np.full((21, 3), np.nan), im=np.full((21, 3), np.nan))
    inject(32, "solve_failed", w=np.where(np.arange(21)[:, None] == 4, np.nan, world[32]))
    inject(34, "reprojection", im=image[34] + np.random.default_rng(9).normal(0, 0.1, (21, 3)))
    est, out = _run({"t_s": seq["t_s"], "world": world, "image": image})
    got = {k: e.reason for k, e in enumerate(out) if not e.valid}
    assert got == expected
    assert est.num_rejected == len(expected) and est.num_valid == 40 - len(expected)
    assert out[-1].num_valid == est.num_valid and out[-1].num_rejected == est.num_rejected
    for e in out:
        assert np.isnan(e.p_CH).all() if not e.valid else (np.isfinite(e.p_CH).all() and 0 <= e.quality <= 1)
    assert est.update(2.0, None, None).reason == "no_hand"


def _camera_points(seq, k):
    """The open hand (all angles 0) at frame k's true pose, in the camera frame [m]."""
    return forward_kinematics(np.zeros(20), rotation=seq["R_CH"][k], translation=seq["p_CH"][k])


def _project(cam):
    uv = cam[:, :2] / cam[:, 2:3] * (INTR.fx, INTR.fy) + (INTR.cx, INTR.cy)
    return np.column_stack([uv / (INTR.width, INTR.height), np.zeros(len(cam))])


def test_a_real_fast_move_is_reacquired_after_the_stated_frames():
    """A lasting 50 cm displacement: rejected as a jump `reacquire_frames` times, then followed."""
    seq = synthetic_sequence(np.random.default_rng(4), INTR, frames=30, pixel_noise_px=0.0, world_noise_m=0.0)
    cam = np.array([_camera_points(seq, k) for k in range(30)])
    q_world = cam - cam.mean(axis=1, keepdims=True)
    cam[15:] += [0.5, 0.0, 0.0]
    image = np.array([_project(c) for c in cam])
    est, out = _run({"t_s": seq["t_s"], "world": q_world, "image": image})
    n = WristPoseConfig().gate.reacquire_frames
    assert [e.reason for e in out[15 : 15 + n]] == ["jump"] * n
    assert all(e.valid for e in out[15 + n :])
    # Restarted from the new pose, not filtered from the old one.
    assert np.linalg.norm(out[15 + n].p_CH - (seq["p_CH"][15 + n] + [0.5, 0, 0])) < 1e-6


def test_a_gap_restarts_the_gate():
    seq = synthetic_sequence(np.random.default_rng(5), INTR, frames=10)
    est, _ = _run(seq)
    far = _camera_points(seq, 9) + [0.5, 0.0, 0.0]
    gap = WristPoseConfig().reset_after_gap_s
    assert not est.update(seq["t_s"][9] + 0.1, far - far.mean(axis=0), _project(far)).valid
    assert est.update(seq["t_s"][9] + gap + 0.1, far - far.mean(axis=0), _project(far)).valid


def test_scale_scales_the_depth():
    seq = synthetic_sequence(np.random.default_rng(6), INTR, frames=1, pixel_noise_px=0.0, world_noise_m=0.0)
    est = WristPoseEstimator(INTR, WristPoseConfig(scale=1.1))
    e = est.update(0.0, seq["world"][0], seq["image"][0])
    assert e.p_CH == pytest.approx(1.1 * seq["p_CH"][0], abs=1e-6)


def test_filter_lag_is_bounded():
    """Step in depth and in rotation at 30 fps: 90 % of the step within 3 frames; the rest lag at most one frame."""
    f, dt = PoseFilter(FilterParams()), 1.0 / 30.0
    R1 = exp_rotation(np.array([0.0, 0.0, 0.5]))
    out = [f(k * dt, np.array([0, 0, 0.5 if k < 5 else 0.7]), np.eye(3) if k < 5 else R1) for k in range(12)]
    depth = np.array([p[2] for p, _ in out])
    turned = np.array([rotation_angle(np.eye(3), R) for _, R in out])
    assert depth[5 + 2] >= 0.5 + 0.9 * 0.2 and turned[5 + 2] >= 0.9 * 0.5
    assert f._ray.rest_lag_samples(dt) <= 1.0


def test_intrinsics_yaml(tmp_path):
    intr = CameraIntrinsics(1280, 720, 910.5, 911.0, 640.2, 359.8, [0.1, -0.2, 0.0, 0.001, 0.05])
    save_intrinsics(intr, tmp_path / "cam.yaml")
    assert load_intrinsics(tmp_path / "cam.yaml") == intr
    d = default_intrinsics(640, 480)
    assert d.fx == d.fy == pytest.approx(320 / np.tan(np.radians(30))) and (d.cx, d.cy) == (320, 240)
    (tmp_path / "bad.yaml").write_text("width: 640\nheight: 480\nfx: 600\nfy: 600\ncx: 320\ncy: 240\nfocal: 3\n")
    with pytest.raises(ConfigError, match="focal"):
        load_intrinsics(tmp_path / "bad.yaml")
    (tmp_path / "short.yaml").write_text("width: 640\nheight: 480\nfx: 600\n")
    with pytest.raises(ConfigError, match="fy is missing"):
        load_intrinsics(tmp_path / "short.yaml")
    with pytest.raises(ConfigError, match="no such intrinsics file"):
        load_intrinsics(tmp_path / "none.yaml")


@pytest.fixture(scope="module")
def real_track():
    from synteleop.tracking import track_video

    path = require_shared("media/human_hand_video.mp4")
    return track_video(path, max_frames=REAL_FRAMES, model_complexity=0)


def test_real_video_is_valid_and_has_no_jumps(real_track):
    """The first 300 frames (MediaPipe lite): valid in >= 95 % of frames with a hand, steps within the stated bound."""
    track = real_track
    est = WristPoseEstimator(default_intrinsics(track.width, track.height))
    out = [est.update(i / track.fps, track.world[i], track.image[i]) if track.detected[i]
           else est.update(i / track.fps, None, None) for i in range(track.frames)]  # fmt: skip
    valid = np.array([e.valid for e in out])
    assert valid[track.detected].mean() >= 0.95, est.rejected_by_reason
    idx = np.flatnonzero(valid)
    pairs = [(a, b) for a, b in zip(idx[:-1], idx[1:], strict=True) if b == a + 1]
    steps = [np.linalg.norm(out[b].p_CH - out[a].p_CH) for a, b in pairs]
    turns = [np.degrees(rotation_angle(out[a].R_CH, out[b].R_CH)) for a, b in pairs]
    assert max(steps) <= REAL_MAX_STEP_M and max(turns) <= REAL_MAX_STEP_DEG, (max(steps), max(turns))


def test_wrist_cli_on_saved_landmarks(tmp_path, capsys):
    seq = synthetic_sequence(np.random.default_rng(7), INTR, frames=40)
    world, image = seq["world"].copy(), seq["image"].copy()
    world[10], image[10] = np.nan, np.nan  # no hand in frame 10
    detected = np.isfinite(world).all(axis=(1, 2))
    n = len(world)
    TrackResult(world, image, detected, np.full(n, "right"), np.ones(n), np.full(n, 8.0), 640, 480,
                30.0).save(tmp_path / "lm.npz")  # fmt: skip
    save_intrinsics(INTR, tmp_path / "cam.yaml")
    out, plot = tmp_path / "poses.npz", tmp_path / "p.png"
    args = ["wrist", str(tmp_path / "lm.npz"), "--intrinsics", str(tmp_path / "cam.yaml"), "--out", str(out)]
    assert cli.main([*args, "--json", "--plot", str(plot)]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["frames"] == 40 and s["valid_rate"] == pytest.approx(39 / 40) and s["valid_rate_detected"] == 1.0
    assert s["ms_per_frame_median"] > 0 and s["mediapipe_ms_per_frame_median"] == 8.0
    assert set(s["p_CH_travel_m"]) == {"x", "y", "z"} and plot.stat().st_size > 0
    with np.load(out) as d:
        assert {"t_s", "p_CH", "R_CH", "valid", "reason"} <= set(d.files)
        assert d["p_CH"].shape == (40, 3) and d["R_CH"].shape == (40, 3, 3) and d["valid"].sum() == 39
        assert d["reason"][10] == "no_hand"
        good = d["valid"]
        assert np.median(np.linalg.norm(d["p_CH"][good] - seq["p_CH"][good], axis=1)) < 0.02


def test_wrist_cli_errors_are_one_line(tmp_path, capsys):
    assert cli.main(["wrist", str(tmp_path / "none.mp4"), "--out", str(tmp_path / "p.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no such video" in err


def test_wrist_cli_on_a_real_clip(tmp_path, capsys):
    """The first 20 frames of the real video through MediaPipe (lite) and the estimator."""
    video = require_shared("media/human_hand_video.mp4")
    out = tmp_path / "poses.npz"
    args = ["wrist", str(video), "--out", str(out), "--json", "--max-frames", "20", "--model-complexity", "0"]
    assert cli.main(args) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["frames"] == 20 and s["valid_rate"] >= 0.9 and s["mediapipe_ms_per_frame_median"] > 0
    with np.load(out) as d:
        assert d["p_CH"].shape == (20, 3) and (d["p_CH"][d["valid"], 2] > 0.2).all()
