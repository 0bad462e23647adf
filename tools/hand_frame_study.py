"""Published hand frame vs a candidate whose x axis also uses the ring and little MCPs (issue 13).

    python -m synteleop.tools.hand_frame_study [--landmarks VIDEO_LANDMARKS.npz] [--samples N] [--json]

Frames (origin at the wrist, y = unit(middle MCP - wrist) in both):
- published (`hand_angles.hand_frame`): x from the middle MCP towards the index MCP (landmark 5);
- candidate: x from the mean of the ring and little MCPs (13, 17) towards the index MCP, a baseline
  about twice as wide; both orthogonalised against y, z = x cross y. Either is rejected when its x
  vector is shorter than MIN_PALM_WIDTH_RATIO of the wrist-middle MCP distance (the same rule), or
  when a landmark is non-finite or a bone is degenerate (shared).

Measures: (a) on the real video's world landmarks, |angle(published) - angle(candidate)| per joint
[deg] (median, p99, max) over the frames both accept; (b) the rejection rate of each frame on views
rolled about the hand's long axis towards edge-on (0 deg: palm facing the camera, 90 deg: edge-on),
with MediaPipe's depth flattened by `depth_scale` (z_C about the hand's mean scaled by it) and the
MediaPipe jitter model (human_grasps.default_jitter, per landmark and camera axis), for the synthetic
hand (random postures) and for the real video's frames re-posed the same way; and on the video as it is.
The candidate "keeps the published angles" when every joint's p99 difference is within TOLERANCE_DEG.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from synteleop.hand_angles import (
    MIN_BONE_RATIO,
    MIN_PALM_WIDTH_RATIO,
    _angles_in_hand_frame,
    hand_frame,
)
from synteleop.joints import HUMAN_JOINT_NAMES
from synteleop.landmarks import BONES, WRIST
from synteleop.vec3 import cross, dot, norm, unit

# Largest per-joint p99 |difference| [deg] that still counts as the same angle definitions.
TOLERANCE_DEG = 2.0
ROLLS_DEG = (0, 60, 80, 90)
DEPTH_SCALES = (0.5, 0.25, 0.1, 0.0)
NOISE_SCALES = (1.0, 3.0)  # multiples of the fitted MediaPipe jitter
_PARENT = np.array([a for a, _ in BONES])
_CHILD = np.array([b for _, b in BONES])


def _x_vector(points: np.ndarray, definition: str) -> np.ndarray:
    """The unnormalised x vector (..., 3) of a frame definition, orthogonalised against y."""
    y = unit(points[..., 9, :] - points[..., WRIST, :])
    if definition == "published":
        x = points[..., 5, :] - points[..., 9, :]
    else:
        x = points[..., 5, :] - 0.5 * (points[..., 13, :] + points[..., 17, :])
    return x - dot(x, y)[..., None] * y


def frame_of(points: np.ndarray, definition: str) -> np.ndarray:
    """R_CH (..., 3, 3), columns x, y, z of the hand frame of `definition` ("published" or "candidate")."""
    if definition == "published":
        return hand_frame(points)
    y = unit(points[..., 9, :] - points[..., WRIST, :])
    x = unit(_x_vector(points, definition))
    return np.stack([x, y, cross(x, y)], axis=-1)


def accepted(points: np.ndarray, definition: str) -> np.ndarray:
    """(...,) bool: finite, non-degenerate bones and x vector longer than MIN_PALM_WIDTH_RATIO palm lengths."""
    finite = np.isfinite(points).all(axis=(-1, -2))
    safe = np.where(finite[..., None, None], points, 0.0)
    length = norm(safe[..., 9, :] - safe[..., WRIST, :])
    with np.errstate(invalid="ignore", divide="ignore"):
        width = norm(_x_vector(safe, definition))
        bones = norm(safe[..., _CHILD, :] - safe[..., _PARENT, :]).min(axis=-1)
        ok = (length > 0) & (width > MIN_PALM_WIDTH_RATIO * length) & (bones > MIN_BONE_RATIO * length)
    return finite & ok


def angles_of(points: np.ndarray, definition: str) -> np.ndarray:
    """Angles (n, 20) [rad] of right-hand landmarks (n, 21, 3) in `definition`'s frame (NaN where rejected)."""
    ok = accepted(points, definition)
    out = np.full((len(points), len(HUMAN_JOINT_NAMES)), np.nan)
    if ok.any():
        good = points[ok]
        ph = np.einsum("nki,nij->nkj", good - good[:, WRIST : WRIST + 1], frame_of(good, definition))
        out[ok] = _angles_in_hand_frame(ph)
    return out


def index_offset_ratio(points: np.ndarray) -> np.ndarray:
    """(n,) distance of the index MCP from the wrist-middle MCP line over the palm length [-]."""
    length = norm(points[..., 9, :] - points[..., WRIST, :])
    return norm(_x_vector(points, "published")) / length


def angle_differences(points: np.ndarray) -> dict:
    """Per joint median / p99 / max |published - candidate| [deg] over the frames both accept."""
    a, b = angles_of(points, "published"), angles_of(points, "candidate")
    both = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    d = np.degrees(np.abs((a[both] - b[both] + np.pi) % (2 * np.pi) - np.pi))
    joints = {
        name: {"median": float(np.median(d[:, j])), "p99": float(np.percentile(d[:, j], 99)), "max": float(d[:, j].max())}
        for j, name in enumerate(HUMAN_JOINT_NAMES)
    }  # fmt: skip
    return {"frames": int(both.sum()), "joints_deg": joints}


def in_hand_frame(points: np.ndarray) -> np.ndarray:
    """Landmarks (n, 21, 3) -> the same in their own published hand frame (wrist at 0); rejected rows NaN."""
    ok = accepted(points, "published")
    out = np.full(points.shape, np.nan)
    good = points[ok]
    out[ok] = np.einsum("nki,nij->nkj", good - good[:, WRIST : WRIST + 1], hand_frame(good))
    return out


def camera_rotation(roll_deg: float) -> np.ndarray:
    """R_CH (3, 3) of the hand rolled by roll_deg about its y axis, seen by the camera of `edge_on_view`."""
    r = np.radians(roll_deg)
    roll = np.array([[np.cos(r), 0.0, np.sin(r)], [0.0, 1.0, 0.0], [-np.sin(r), 0.0, np.cos(r)]])
    return np.diag([1.0, -1.0, -1.0]) @ roll


def edge_on_view(points_h: np.ndarray, roll_deg: float, depth_scale: float, sigma: np.ndarray, rng) -> np.ndarray:
    """Hand-frame landmarks (n, 21, 3) [m] seen by a camera after rolling the hand by roll_deg about its y axis.

    Camera C: x_C = x_H, y_C = -y_H, z_C = -z_H at roll 0 (palm towards the camera); MediaPipe's depth
    flattened by depth_scale about the hand's mean z_C; Gaussian jitter sigma (21, 3) [m] per camera axis.
    """
    pc = points_h @ camera_rotation(roll_deg).T
    mean_z = pc[..., 2].mean(axis=-1, keepdims=True)
    pc[..., 2] = mean_z + depth_scale * (pc[..., 2] - mean_z)
    return pc + rng.normal(size=pc.shape) * sigma


def rejection_sweep(points_h: np.ndarray, sigma: np.ndarray, seed: int = 0) -> list[dict]:
    """Rejection rate of each definition and the median index offset ratio per (noise, depth_scale, roll)."""
    rows = []
    for noise in NOISE_SCALES:
        for depth_scale in DEPTH_SCALES:
            for roll in ROLLS_DEG:
                rng = np.random.default_rng([seed, roll, int(100 * depth_scale), int(10 * noise)])
                pc = edge_on_view(points_h, roll, depth_scale, noise * sigma, rng)
                rows.append(_sweep_row(pc, camera_rotation(roll)[:, 0], noise, depth_scale, roll))
    return rows


def _sweep_row(pc: np.ndarray, x_true: np.ndarray, noise: float, depth_scale: float, roll: float) -> dict:
    """Rejection rate and median x-axis error [deg] of the accepted frames (vs the hand's true x_H in C)."""
    row = {"noise_scale": noise, "depth_scale": depth_scale, "roll_deg": roll,
           "index_offset_median": float(np.median(index_offset_ratio(pc)))}  # fmt: skip
    for definition in ("published", "candidate"):
        ok = accepted(pc, definition)
        x = frame_of(pc[ok], definition)[:, :, 0]
        err = np.degrees(np.arccos(np.clip(x @ x_true, -1.0, 1.0)))
        row[f"rejected_{definition}"] = float(1.0 - ok.mean())
        row[f"x_error_median_deg_{definition}"] = float(np.median(err)) if ok.any() else float("nan")
    return row


def synthetic_truth_error(samples: int, seed: int = 0) -> dict:
    """Median / max |angle - truth| [deg] of each definition on noise-free synthetic hands (random postures)."""
    from synteleop.synthetic_hand import forward_kinematics, sample_postures

    q = sample_postures(np.random.default_rng(seed), samples)
    pts = forward_kinematics(q)
    out = {}
    for definition in ("published", "candidate"):
        d = np.degrees(np.abs(angles_of(pts, definition) - q))
        out[definition] = {"median_deg": float(np.nanmedian(d)), "max_deg": float(np.nanmax(d))}
    return out


def study(video_world: np.ndarray | None, samples: int = 2000, seed: int = 0) -> dict:
    """The whole measurement (see the module docstring); video_world: real world landmarks (n, 21, 3) or None."""
    from synteleop.human_grasps import default_jitter
    from synteleop.synthetic_hand import forward_kinematics, sample_postures

    sigma = default_jitter()
    synthetic_h = forward_kinematics(sample_postures(np.random.default_rng(seed), samples))
    result = {
        "tolerance_p99_deg": TOLERANCE_DEG,
        "min_palm_width_ratio": MIN_PALM_WIDTH_RATIO,
        "synthetic_truth": synthetic_truth_error(samples, seed),
        "synthetic_sweep": rejection_sweep(synthetic_h, sigma, seed),
    }
    if video_world is not None:
        w = video_world[np.isfinite(video_world).all(axis=(1, 2))]
        result["video"] = {
            "frames": len(w),
            "index_offset_median": float(np.median(index_offset_ratio(w))),
            "rejected_published": float(1.0 - accepted(w, "published").mean()),
            "rejected_candidate": float(1.0 - accepted(w, "candidate").mean()),
            "differences": angle_differences(w),
            "sweep": rejection_sweep(in_hand_frame(w)[accepted(w, "published")], sigma, seed),
        }
    result["decision"] = decide(result)
    return result


def decide(result: dict) -> dict:
    """Adopt only if the angles agree within the tolerance and the candidate rejects fewer frames."""
    sweeps = result["synthetic_sweep"] + result.get("video", {}).get("sweep", [])
    fewer = sum(r["rejected_candidate"] for r in sweeps) < sum(r["rejected_published"] for r in sweeps)
    if "video" in result:
        worst = max(j["p99"] for j in result["video"]["differences"]["joints_deg"].values())
    else:
        worst = result["synthetic_truth"]["candidate"]["max_deg"]
    keeps = worst <= TOLERANCE_DEG
    return {"keeps_angles": keeps, "worst_p99_deg": worst, "rejects_fewer": fewer, "adopt": keeps and fewer}


def format_report(r: dict) -> str:
    lines = ["synthetic hand, noise-free: |angle - truth| median/max [deg]: "
             + ", ".join(f"{k} {v['median_deg']:.2f}/{v['max_deg']:.2f}" for k, v in r["synthetic_truth"].items())]  # fmt: skip
    sweeps = [("synthetic hand", r["synthetic_sweep"])]
    if "video" in r:
        v = r["video"]
        lines.append(f"real video: {v['frames']} frames, index offset median {v['index_offset_median']:.3f}, "
                     f"rejected published {v['rejected_published']:.2%}, candidate {v['rejected_candidate']:.2%}")  # fmt: skip
        lines.append(f"|published - candidate| [deg] over {v['differences']['frames']} frames: joint median p99 max")
        for name, j in v["differences"]["joints_deg"].items():
            lines.append(f"  {name:22s} {j['median']:6.2f} {j['p99']:6.2f} {j['max']:6.2f}")
        sweeps.append(("real video frames re-posed", v["sweep"]))
    for title, rows in sweeps:
        lines.append(f"{title}: noise_scale depth_scale roll_deg index_offset_median | rejected published candidate"
                     " | median x-axis error [deg] of the accepted: published candidate")  # fmt: skip
        for row in rows:
            lines.append(f"  {row['noise_scale']:3.1f} {row['depth_scale']:4.2f} {row['roll_deg']:3d} "
                         f"{row['index_offset_median']:6.3f} "
                         f"{row['rejected_published']:8.2%} {row['rejected_candidate']:8.2%} "
                         f"{row['x_error_median_deg_published']:6.1f} {row['x_error_median_deg_candidate']:6.1f}")  # fmt: skip
    d = r["decision"]
    lines.append(f"keeps angles (worst p99 {d['worst_p99_deg']:.2f} deg <= {r['tolerance_p99_deg']}): "
                 f"{d['keeps_angles']}; rejects fewer: {d['rejects_fewer']}; adopt: {d['adopt']}")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hand_frame_study", description=__doc__.splitlines()[0])
    parser.add_argument("--landmarks", help="npz of the real video's landmarks (synteleop angles --save-landmarks)")
    parser.add_argument("--samples", type=int, default=2000, help="synthetic postures")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    world = None
    if args.landmarks:
        from synteleop.landmarks import mirror_x
        from synteleop.tracking import TrackResult

        track = TrackResult.load(args.landmarks)
        left = track.handedness == "left"
        world = np.where(left[:, None, None], mirror_x(track.world), track.world)[track.detected]
    result = study(world, args.samples)
    print(json.dumps(result) if args.json else format_report(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
