"""`synteleop roundtrip`: accuracy of landmarks -> angles on the synthetic hand.

Random plausible postures (uniform in synthetic_hand.POSTURE_RANGES) in random
wrist orientations are rendered to 21 landmarks, optionally perturbed with
isotropic Gaussian noise (sigma in mm per coordinate), and turned back into
angles. Prints the median, 95th percentile and max absolute angle error
(degrees, wrapped to [-180, 180)) per noise level over the accepted frames,
and the share (and, in --json, the number `rejected_frames`) of frames
rejected as degenerate, which are skipped.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from synteleop.hand_angles import landmarks_to_angles_batch
from synteleop.synthetic_hand import forward_kinematics, random_rotations, sample_postures


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--samples", type=int, default=5000, help="postures per noise level")
    parser.add_argument("--noise-mm", type=float, nargs="+", default=[0.0, 2.0, 5.0], help="landmark noise sigma [mm]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def roundtrip_errors(samples: int, noise_m: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(absolute angle errors (n, 20) [rad], NaN where rejected; valid mask (n,))."""
    rng = np.random.default_rng(seed)
    q = sample_postures(rng, samples)
    points = forward_kinematics(
        q, rotation=random_rotations(rng, samples), translation=rng.normal(0, 0.2, (samples, 3))
    )
    if noise_m > 0:
        points = points + rng.normal(0.0, noise_m, points.shape)
    angles, valid = landmarks_to_angles_batch(points)
    err = np.abs((angles - q + np.pi) % (2 * np.pi) - np.pi)
    return err, valid


def run(args: argparse.Namespace) -> int:
    results = {}
    for noise in args.noise_mm:
        err, valid = roundtrip_errors(args.samples, noise / 1000.0, args.seed)
        good = np.degrees(err[valid]) if valid.any() else np.full(1, np.nan)
        results[f"{noise:g}"] = {
            "median_deg": float(np.median(good)),
            "p95_deg": float(np.percentile(good, 95)),
            "max_deg": float(good.max()),
            "rejected": float(1.0 - valid.mean()),
            "rejected_frames": int((~valid).sum()),
        }
    if args.json:
        print(json.dumps({"samples": args.samples, "noise_mm": results}))
    else:
        print(f"{args.samples} random postures per level; angle error [deg]")
        print("noise [mm]   median     p95      max   rejected")
        for noise, r in results.items():
            print(f"{noise:>10s} {r['median_deg']:8.3f} {r['p95_deg']:8.3f} {r['max_deg']:8.3f} {r['rejected']:9.2%}")
    return 0
