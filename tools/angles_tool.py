"""`synteleop angles VIDEO_OR_NPZ`: the hand-model core over a whole recording.

Runs MediaPipe Hands on a video (or reads landmarks saved with
--save-landmarks / TrackResult.save), computes the 20 human angles per frame,
their reconstruction error through k = 1..4 synergies of the default basis,
and the Allegro targets of the published map; prints a summary (or one JSON
object with --json) and plots the traces with --plot.

The map clamps its output to the model's joint limits, so the targets are
within limits by construction. What the recording says about the map is its
output before that clamp (`allegro_unclamped_min/max`) and how many frames
needed the clamp (`frames_clamped`, and per joint `frames_clamped_per_joint`);
`allegro_within_limits` is true iff no valid frame needed it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from synteleop.allegro_map import ALLEGRO_JOINT_ROLES, AllegroMap, allegro_limits_from_model
from synteleop.hand_angles import landmarks_to_angles_batch
from synteleop.joints import HUMAN_JOINT_NAMES
from synteleop.landmarks import image_to_metric
from synteleop.robot import ALLEGRO_DIGIT_JOINTS, ALLEGRO_JOINT_NAMES
from synteleop.synergies import PROJECTION_MODES, SynergyBasis, default_basis, reconstruction_rmse
from synteleop.tracking import TrackResult, track_video

KS = (1, 2, 3, 4)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="a video file, or an .npz of saved landmarks")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plot", help="write angle / target / reconstruction plots (PNG)")
    parser.add_argument("--save-landmarks", help="save the tracked landmarks (.npz) for later runs")
    parser.add_argument(
        "--landmarks", choices=["world", "image"], default="world", help="which MediaPipe landmarks to use"
    )
    parser.add_argument("--mode", choices=PROJECTION_MODES, default="linear", help="synergy projection")
    parser.add_argument("--basis", help="synergy basis JSON (default: the packaged West & Hogan basis)")
    parser.add_argument("--map", dest="map_file", help="Allegro map YAML (default: the published map)")
    parser.add_argument(
        "--model-complexity", type=int, choices=[0, 1], default=1, help="MediaPipe model (0 lite, 1 full)"
    )
    parser.add_argument("--mirrored", action="store_true", help="the video is mirrored (selfie view)")
    parser.add_argument("--max-frames", type=int, help="stop after this many frames")
    parser.add_argument("--drake-models", help="local drake_models folder (default: $SYNTELEOP_DRAKE_MODELS)")


def run(args: argparse.Namespace) -> int:
    path = Path(args.input)
    try:
        if path.suffix.lower() == ".npz":
            track = TrackResult.load(path)
        else:
            track = track_video(
                path,
                progress=not args.json,
                max_frames=args.max_frames,
                model_complexity=args.model_complexity,
                mirrored=args.mirrored,
            )
        basis = SynergyBasis.load(args.basis) if args.basis else default_basis()
        allegro_map = AllegroMap.from_yaml(args.map_file, allegro_limits_from_model(args.drake_models))
    except (FileNotFoundError, ValueError) as exc:
        print(f"synteleop angles: error: {exc}", file=sys.stderr)
        return 2
    if args.save_landmarks:
        track.save(args.save_landmarks)
    summary, series = summarise(track, basis, allegro_map, landmarks=args.landmarks, mode=args.mode)
    if args.plot:
        plot_summary(series, summary, args.plot)
        summary["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary(summary)
    return 0


def summarise(
    track: TrackResult, basis: SynergyBasis, allegro_map: AllegroMap, *, landmarks: str = "world", mode: str = "linear"
):
    """(JSON-able summary, per-frame series) of a tracked recording."""
    if landmarks == "image":
        if track.width <= 0 or track.height <= 0:
            raise ValueError("image landmarks need the image size, which this file does not have")
        points = image_to_metric(track.image, track.width, track.height)
    else:
        points = track.world
    angles = np.full((track.frames, len(HUMAN_JOINT_NAMES)), np.nan)
    valid = np.zeros(track.frames, dtype=bool)
    for hand in ("right", "left"):
        rows = track.handedness == hand
        if rows.any():
            angles[rows], valid[rows] = landmarks_to_angles_batch(points[rows], hand)
    good = angles[valid]
    allegro = np.full((track.frames, len(ALLEGRO_JOINT_NAMES)), np.nan)
    unclamped = np.full_like(allegro, np.nan)
    projected = {k: np.full_like(angles, np.nan) for k in KS}
    if valid.any():
        allegro[valid] = allegro_map(good)
        unclamped[valid] = allegro_map.unclamped(good)
        for k in KS:
            projected[k][valid] = basis.projector(k, mode).reconstruct(good)
    lim = allegro_map.limits
    # Valid frames x joints whose published formula lands outside the limits (the clamp changed them).
    outside = (unclamped[valid] < lim.lower) | (unclamped[valid] > lim.upper)
    ms = track.ms_per_frame[np.isfinite(track.ms_per_frame)]
    summary = {
        "frames": track.frames,
        "detection_rate": float(track.detected.mean()) if track.frames else 0.0,
        "valid_rate": float(valid.mean()) if track.frames else 0.0,
        # Detected frames without angles (NaN/inf, degenerate palm or bone): counted and skipped.
        "frames_rejected_invalid": int((track.detected & ~valid).sum()),
        "valid_frames": int(valid.sum()),
        "ms_per_frame_median": float(np.median(ms)) if ms.size else None,
        "landmarks": landmarks,
        "projection": mode,
        "basis_id": basis.basis_id,
        "angles_min": _by_name(HUMAN_JOINT_NAMES, np.min(good, axis=0) if good.size else None),
        "angles_max": _by_name(HUMAN_JOINT_NAMES, np.max(good, axis=0) if good.size else None),
        "reconstruction_rmse_rad": {str(k): v for k, v in reconstruction_rmse(basis, good, KS, mode).items()}
        if good.size
        else {},
        "allegro_min": _by_name(ALLEGRO_JOINT_NAMES, np.min(allegro[valid], axis=0) if valid.any() else None),
        "allegro_max": _by_name(ALLEGRO_JOINT_NAMES, np.max(allegro[valid], axis=0) if valid.any() else None),
        "allegro_unclamped_min": _by_name(
            ALLEGRO_JOINT_NAMES, np.min(unclamped[valid], axis=0) if valid.any() else None
        ),
        "allegro_unclamped_max": _by_name(
            ALLEGRO_JOINT_NAMES, np.max(unclamped[valid], axis=0) if valid.any() else None
        ),
        "frames_clamped": int(outside.any(axis=1).sum()),
        "frames_clamped_per_joint": {
            n: int(c) for n, c in zip(ALLEGRO_JOINT_NAMES, outside.sum(axis=0), strict=True) if c
        },
        "allegro_within_limits": bool(valid.any() and not outside.any()),
    }
    series = {"angles": angles, "allegro": allegro, "projected": projected, "fps": track.fps, "limits": lim}
    return summary, series


def _by_name(names, values) -> dict[str, float]:
    return {} if values is None else {n: float(v) for n, v in zip(names, values, strict=True)}


def print_summary(s: dict) -> None:
    print(f"frames {s['frames']}, hand detected in {s['detection_rate']:.1%}, valid angles in {s['valid_rate']:.1%}")
    print(f"detected frames rejected (NaN/inf or degenerate hand) and skipped: {s['frames_rejected_invalid']}")
    if s["ms_per_frame_median"] is not None:
        print(f"MediaPipe median {s['ms_per_frame_median']:.1f} ms/frame")
    print(f"angle ranges [deg] ({s['landmarks']} landmarks):")
    for name in HUMAN_JOINT_NAMES:
        if name in s["angles_min"]:
            print(f"  {name:22s} {np.degrees(s['angles_min'][name]):7.1f} .. {np.degrees(s['angles_max'][name]):7.1f}")
    print(f"synergy reconstruction RMSE [rad] ({s['projection']}, basis {s['basis_id']}):")
    for k, v in s["reconstruction_rmse_rad"].items():
        print(f"  k={k}: {v:.3f}")
    print("Allegro target ranges [rad], before the clamp to the limits -> after it:")
    for name in ALLEGRO_JOINT_NAMES:
        if name in s["allegro_min"]:
            lo, hi = s["allegro_min"][name], s["allegro_max"][name]
            raw_lo, raw_hi = s["allegro_unclamped_min"][name], s["allegro_unclamped_max"][name]
            clamped = s["frames_clamped_per_joint"].get(name, 0)
            note = f"  (clamped in {clamped} frames)" if clamped else ""
            print(
                f"  {name:9s} {ALLEGRO_JOINT_ROLES[name]:15s} {raw_lo:6.3f} .. {raw_hi:6.3f} -> {lo:6.3f} .. {hi:6.3f}{note}"
            )
    print(f"frames whose map output needed the clamp to the limits: {s['frames_clamped']} of {s['valid_frames']}")


def plot_summary(series: dict, summary: dict, path: str | Path) -> None:
    """Angle traces per finger, reconstruction error vs k, and Allegro targets with limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    angles, allegro, lim = series["angles"], series["allegro"], series["limits"]
    t = np.arange(angles.shape[0]) / (series["fps"] or 30.0)
    fig, axes = plt.subplots(3, 3, figsize=(16, 11), sharex=False)
    groups = [("thumb", range(0, 4))] + [
        (f, range(4 + 4 * i, 8 + 4 * i)) for i, f in enumerate(("index", "middle", "ring", "little"))
    ]
    for ax, (title, cols) in zip(axes.flat[:5], groups, strict=True):
        for c in cols:
            ax.plot(t, np.degrees(angles[:, c]), lw=1, label=HUMAN_JOINT_NAMES[c].split("_", 1)[1])
        ax.set_title(f"{title} angles")
        ax.set_ylabel("deg")
        ax.legend(fontsize=7, loc="upper right")
    ax = axes.flat[5]
    ks = [int(k) for k in summary["reconstruction_rmse_rad"]]
    ax.bar(ks, [np.degrees(v) for v in summary["reconstruction_rmse_rad"].values()], color="tab:purple")
    ax.set_xticks(ks)
    ax.set_xlabel("synergies k")
    ax.set_ylabel("RMSE [deg]")
    ax.set_title(f"reconstruction error ({summary['projection']})")
    for ax, (title, cols) in zip(
        axes.flat[6:],
        [
            ("index + middle", [*ALLEGRO_DIGIT_JOINTS["index"], *ALLEGRO_DIGIT_JOINTS["middle"]]),
            ("ring", ALLEGRO_DIGIT_JOINTS["ring"]),
            ("thumb", ALLEGRO_DIGIT_JOINTS["thumb"]),
        ],
        strict=True,
    ):
        for c in cols:
            (line,) = ax.plot(
                t, allegro[:, c], lw=1, label=f"{ALLEGRO_JOINT_NAMES[c]} {ALLEGRO_JOINT_ROLES[ALLEGRO_JOINT_NAMES[c]]}"
            )
            ax.axhline(lim.upper[c], color=line.get_color(), lw=0.5, ls=":")
        ax.set_title(f"Allegro targets: {title}")
        ax.set_ylabel("rad")
        ax.set_xlabel("time [s]")
        ax.legend(fontsize=6, loc="upper right", ncol=2)
    fig.suptitle(
        f"{summary['frames']} frames, detection {summary['detection_rate']:.1%}, "
        f"{summary['landmarks']} landmarks, basis {summary['basis_id']}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
