"""`synteleop wrist VIDEO_OR_CAMERA [--intrinsics FILE] --out poses.npz [--json] [--plot out.png]`.

The wrist's 6-DoF pose in the camera frame per frame (camera.WristPoseEstimator
over MediaPipe Hands): a video file, a camera index (OpenCV), or landmarks
saved by `synteleop angles --save-landmarks` (.npz). Writes an npz with
`t_s` (n,) [s], `p_CH` (n, 3) [m], `R_CH` (n, 3, 3), `valid` (n,), `reason`
(n,) ("" or why the frame has no pose), `reprojection_px` (n,) and `quality`
(n,); invalid frames hold NaN poses. The last line of --json has `frames`,
`valid_rate`, `ms_per_frame_median` (the pose's checks, solve and filter),
`mediapipe_ms_per_frame_median`, and the per-axis range and travel of p_CH.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from synteleop.camera import (
    CameraIntrinsics,
    WristPoseConfig,
    WristPoseEstimator,
    check_image_size,
    default_intrinsics,
    load_intrinsics,
)
from synteleop.config import ConfigError, load_config
from synteleop.hand_pose import REASONS, rotvec
from synteleop.tracking import TrackResult


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="a video file, a camera index, or an .npz of saved landmarks")
    parser.add_argument("--intrinsics", help="camera intrinsics YAML (default: 60 deg horizontal field of view)")
    parser.add_argument("--config", help="WristPoseConfig YAML (gate bounds, filter, scale)")
    parser.add_argument("--out", required=True, help="write the poses here (.npz)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plot", help="write p_CH and rotation traces with the rejections marked (PNG)")
    parser.add_argument("--model-complexity", type=int, choices=[0, 1], default=1, help="MediaPipe (0 lite, 1 full)")
    parser.add_argument("--max-frames", type=int, help="stop after this many frames (a camera runs until Ctrl-C)")


class SourceError(ValueError):
    """The input cannot be read."""


def frames_of(source: str, max_frames: int | None, model_complexity: int):
    """((width, height, fps), iterator of (t_s, world | None, image | None, mediapipe_ms | nan))."""
    if source.lower().endswith(".npz"):
        return _saved(source, max_frames)
    return _tracked(source, max_frames, model_complexity)


def _saved(path: str, max_frames: int | None):
    if not Path(path).is_file():
        raise SourceError(f"no such file: {path}")
    track = TrackResult.load(path)
    if track.width <= 0 or track.height <= 0:
        raise SourceError(f"{path}: no image size (image_size) saved with the landmarks")
    n = track.frames if max_frames is None else min(track.frames, max_frames)

    def rows():
        for i in range(n):
            found = track.detected[i]
            yield (i / track.fps, track.world[i] if found else None, track.image[i] if found else None,
                   float(track.ms_per_frame[i]))  # fmt: skip

    return (track.width, track.height, track.fps), rows(), n


def _tracked(source: str, max_frames: int | None, model_complexity: int):
    import cv2

    from synteleop.tracking import MediaPipeHandTracker

    camera = source.isdigit()
    if not camera and not Path(source).is_file():
        raise SourceError(f"no such video: {source}")
    cap = cv2.VideoCapture(int(source) if camera else source)
    if not cap.isOpened():
        raise SourceError(f"cannot open {'camera ' + source if camera else source}")
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
    count = None if camera else int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    total = min(x for x in (count, max_frames) if x is not None) if (count or max_frames) else None

    def rows():
        start = time.monotonic()
        with MediaPipeHandTracker(model_complexity=model_complexity) as tracker:
            index = 0
            while max_frames is None or index < max_frames:
                ok, frame = cap.read()
                if not ok:
                    break
                t_s = time.monotonic() - start if camera else index / fps
                t0 = time.perf_counter()
                found = tracker.process(frame)
                ms = (time.perf_counter() - t0) * 1e3
                yield t_s, found[0].world if found else None, found[0].image if found else None, ms
                index += 1
        cap.release()

    return (*size, fps), rows(), total


def run(args: argparse.Namespace) -> int:
    try:
        (width, height, fps), rows, total = frames_of(args.input, args.max_frames, args.model_complexity)
        intr = load_intrinsics(args.intrinsics) if args.intrinsics else default_intrinsics(width, height)
        config = load_config(WristPoseConfig, args.config)
    except (SourceError, ConfigError, ValueError) as exc:
        print(f"synteleop wrist: error: {exc}", file=sys.stderr)
        return 2
    try:
        check_image_size(intr, width, height)
    except ConfigError as exc:
        print(f"synteleop wrist: error: {exc}", file=sys.stderr)
        return 2
    if not args.json:
        from tqdm import tqdm

        rows = tqdm(rows, total=total, unit="frame", desc="wrist")
    poses, estimator = estimate(rows, intr, config)
    np.savez_compressed(args.out, **poses)
    summary = summarise(poses, estimator)
    summary["out"] = str(args.out)
    if args.plot:
        plot_poses(poses, args.plot)
        summary["plot"] = str(args.plot)
    print(json.dumps(summary) if args.json else _text(summary))
    return 0


def estimate(rows, intr: CameraIntrinsics, config: WristPoseConfig) -> tuple[dict, WristPoseEstimator]:
    """The npz's arrays over (t_s, world, image, mediapipe_ms) rows, and the estimator (its counters)."""
    estimator = WristPoseEstimator(intr, config)
    out = {k: [] for k in ("t_s", "p_CH", "R_CH", "valid", "reason", "reprojection_px", "quality", "solve_ms",
                           "mediapipe_ms", "detected")}  # fmt: skip
    for t_s, world, image, mediapipe_ms in rows:
        e = estimator.update(t_s, world, image)
        for key, value in (("t_s", t_s), ("p_CH", e.p_CH), ("R_CH", e.R_CH), ("valid", e.valid), ("reason", e.reason),
                           ("reprojection_px", e.reprojection_px), ("quality", e.quality), ("solve_ms", e.solve_ms),
                           ("mediapipe_ms", mediapipe_ms), ("detected", world is not None)):  # fmt: skip
            out[key].append(value)
    arrays = {k: np.array(v) for k, v in out.items()}
    arrays["p_CH"] = arrays["p_CH"].reshape(-1, 3)
    arrays["R_CH"] = arrays["R_CH"].reshape(-1, 3, 3)
    arrays["valid"] = arrays["valid"].astype(bool).reshape(-1)
    arrays["reason"] = arrays["reason"].astype(f"U{max(len(r) for r in REASONS)}").reshape(-1)
    return arrays, estimator


def summarise(poses: dict, estimator: WristPoseEstimator) -> dict:
    """JSON-able summary: counts, rates, median costs [ms], per-axis range and travel of p_CH [m]."""
    n, valid, detected = len(poses["t_s"]), poses["valid"], poses["detected"].astype(bool)
    p = poses["p_CH"][valid]
    mp_ms = poses["mediapipe_ms"][np.isfinite(poses["mediapipe_ms"])]
    axes = ("x", "y", "z")
    return {
        "frames": n,
        "detected_frames": int(detected.sum()),
        "valid_frames": int(valid.sum()),
        "valid_rate": float(valid.mean()) if n else 0.0,
        "valid_rate_detected": float(valid[detected].mean()) if detected.any() else 0.0,
        "rejected": {r: int(c) for r, c in sorted(estimator.rejected_by_reason.items()) if r != "no_hand"},
        "ms_per_frame_median": float(np.median(poses["solve_ms"])) if n else None,
        "mediapipe_ms_per_frame_median": float(np.median(mp_ms)) if mp_ms.size else None,
        "reprojection_px_median": float(np.median(poses["reprojection_px"][valid])) if valid.any() else None,
        "p_CH_min_m": dict(zip(axes, p.min(axis=0).tolist(), strict=True)) if p.size else {},
        "p_CH_max_m": dict(zip(axes, p.max(axis=0).tolist(), strict=True)) if p.size else {},
        "p_CH_travel_m": dict(zip(axes, np.ptp(p, axis=0).tolist(), strict=True)) if p.size else {},
    }


def _text(s: dict) -> str:
    travel = ", ".join(f"{k} {v * 100:.1f}" for k, v in s["p_CH_travel_m"].items())
    mp = s["mediapipe_ms_per_frame_median"]
    return (f"{s['frames']} frames, hand in {s['detected_frames']}, pose valid in {s['valid_frames']} "
            f"({s['valid_rate']:.1%}); rejected {s['rejected'] or 'none'}\n"
            f"pose {s['ms_per_frame_median']:.2f} ms/frame median"
            + (f", MediaPipe {mp:.1f} ms/frame" if mp is not None else "")
            + f"; p_CH travel [cm]: {travel or '-'}\nwrote {s['out']}")  # fmt: skip


def plot_poses(poses: dict, path: str | Path) -> None:
    """p_CH (lateral, depth) and R_CH relative to the first valid frame (rotation vector) over time, the rejected
    frames marked by reason."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, valid = poses["t_s"], poses["valid"]
    angles = np.full((len(t), 3), np.nan)
    good = np.flatnonzero(valid)
    for i in good:
        angles[i] = np.degrees(rotvec(poses["R_CH"][good[0]].T @ poses["R_CH"][i]))
    fig, (ax_xy, ax_z, ax_r) = plt.subplots(3, 1, figsize=(12, 9), sharex=True)
    for k, axis in enumerate("xy"):
        ax_xy.plot(t, poses["p_CH"][:, k], lw=1, label=f"p_CH {axis}")
    ax_z.plot(t, poses["p_CH"][:, 2], lw=1, color="C2", label="p_CH z (depth)")
    for k, axis in enumerate("xyz"):
        ax_r.plot(t, angles[:, k], lw=1, label=f"rotation vector {axis}")
    for ax in (ax_xy, ax_z, ax_r):
        for j, reason in enumerate(r for r in REASONS if (poses["reason"] == r).any()):
            ticks = t[poses["reason"] == reason]
            ax.plot(ticks, np.full(len(ticks), ax.get_ylim()[0]), "|", ms=10, color=f"C{3 + j}", label=reason)
        ax.legend(fontsize=7, loc="upper right")
    ax_xy.set_ylabel("m (camera frame)")
    ax_z.set_ylabel("m")
    ax_r.set_ylabel("deg from the first valid frame")
    ax_r.set_xlabel("t [s]")
    ax_xy.set_title(f"wrist pose: {int(valid.sum())} of {len(t)} frames valid")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# The synthetic camera's MediaPipe-like noise: white noise on the image points [px] and on the world landmarks [m]
# (the fitted MediaPipe jitter, data/mediapipe_jitter.json, is 0.08-1.2 mm per landmark and axis; 2 mm is above it).
SYNTHETIC_PIXEL_NOISE_PX = 1.5
SYNTHETIC_WORLD_NOISE_M = 0.002


def synthetic_sequence(rng: np.random.Generator, intr: CameraIntrinsics, frames: int = 60, fps: float = 30.0,
                       pixel_noise_px: float = SYNTHETIC_PIXEL_NOISE_PX,
                       world_noise_m: float = SYNTHETIC_WORLD_NOISE_M) -> dict:  # fmt: skip
    """A synthetic hand moving smoothly in front of a pinhole camera `intr` (no distortion), MediaPipe-style.

    One random posture; the palm tilted up to 40 degrees from facing the camera; over the sequence the hand turns
    by sin(t) times a random rotation vector (0.3 rad standard deviation per axis) and moves by sin(t) times a
    random offset (0.04 m per axis); the wrist starts at 0.45-0.75 m depth. Returns `t_s` (n,), `world` (n, 21, 3)
    [m] (camera-aligned, centred on the hand, with noise), `image` (n, 21, 3) (normalised, with noise) and the
    truth `p_CH` (n, 3) [m], `R_CH` (n, 3, 3).
    """
    from synteleop.hand_pose import exp_rotation
    from synteleop.synthetic_hand import forward_kinematics, sample_postures

    q = sample_postures(rng, 1)[0]
    # Palm towards the camera: H's y up in the image (-y of C), z (out of the palm) towards the camera (-z of C).
    facing = np.diag([1.0, -1.0, -1.0])
    tilt = rng.normal(size=3)
    R0 = exp_rotation(tilt / np.linalg.norm(tilt) * rng.uniform(0.0, 0.7)) @ facing
    p0 = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.45, 0.75)])
    turn, move = rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.04
    t = np.arange(frames) / fps
    R = np.array([exp_rotation(turn * np.sin(ti)) @ R0 for ti in t])
    p = p0 + np.sin(t)[:, None] * move
    cam = forward_kinematics(np.broadcast_to(q, (frames, q.size)), rotation=R, translation=p)
    uv = cam[..., :2] / cam[..., 2:3] * (intr.fx, intr.fy) + (intr.cx, intr.cy)
    uv += rng.normal(0.0, pixel_noise_px, uv.shape)
    depth = cam[..., 2:3]
    z_rel = (depth - depth[:, :1]) * intr.fx / (depth[:, :1] * intr.width)
    image = np.concatenate([uv / (intr.width, intr.height), z_rel], axis=-1)
    world = cam - cam.mean(axis=1, keepdims=True) + rng.normal(0.0, world_noise_m, cam.shape)
    return {"t_s": t, "world": world, "image": image, "p_CH": p, "R_CH": R}
