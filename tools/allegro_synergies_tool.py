"""Fit the Allegro synergy basis (synteleop/data/allegro_synergies.json) from retargeted real-video postures.

    python -m synteleop.tools.allegro_synergies_tool [--landmarks LANDMARKS.npz] [--out PATH]

The real video's MediaPipe world landmarks (an npz of `synteleop angles VIDEO
--save-landmarks`, else tracked from ../shared/media/human_hand_video.mp4) are
retargeted frame by frame with the packaged joint-space `vector` retargeter
(synteleop/config/retarget_vector.yaml); the 16 Allegro joint angles of all
detected frames that `human_points` accepts are fitted by mean-centred SVD
(frames with a degenerate palm are skipped and counted in the printed summary) (`synergies.fit_synergies`).
The basis is what `VectorRetargeter` searches when `synergies = k > 0`
(q = mean + V_k c). Regenerate the committed file with

    synteleop angles ../shared/media/human_hand_video.mp4 --save-landmarks /tmp/video_landmarks.npz
    python -m synteleop.tools.allegro_synergies_tool --landmarks /tmp/video_landmarks.npz
"""

import argparse
import dataclasses
import hashlib

import numpy as np

from synteleop.data import data_path
from synteleop.robot import ALLEGRO_JOINT_NAMES
from synteleop.synergies import fit_synergies
from synteleop.vector_retarget import (
    DEFAULT_BASIS_FILE,
    VectorRetargeter,
    load_retarget_config,
    read_allegro_chains,
    usable_human_points,
)

DEFAULT_OUT = data_path(DEFAULT_BASIS_FILE)


def retarget_frames(frames_world: np.ndarray) -> tuple[np.ndarray, int]:
    """(Allegro postures (m, 16) [rad] of the packaged joint-space vector retargeter over the consecutive
    usable frames, the number of frames skipped as unusable: NaN/inf or a degenerate palm)."""
    config = dataclasses.replace(load_retarget_config(None, "vector"), synergies=0)
    chains = read_allegro_chains()
    retargeter = VectorRetargeter(config, chains.lower, chains.upper, chains=chains)
    hps, keep = usable_human_points(frames_world, "right")
    return np.array([retargeter.solve(hp) for hp in hps]).reshape(-1, 16), int((~keep).sum())


def main(argv: list[str] | None = None) -> int:
    from synteleop.tools.retarget_bench import load_frames

    parser = argparse.ArgumentParser(prog="allegro_synergies_tool", description=__doc__.splitlines()[0])
    parser.add_argument("--landmarks", help="npz of world landmarks (synteleop angles --save-landmarks)")
    parser.add_argument("--out", default=str(DEFAULT_OUT))
    args = parser.parse_args(argv)
    frames = load_frames(args.landmarks)
    postures, rejected = retarget_frames(frames)
    config = dataclasses.asdict(load_retarget_config(None, "vector"))
    provenance = {
        "name": "allegro_vector_real_video",
        "source": "human_hand_video.mp4 (../shared/media), MediaPipe world landmarks of the detected frames",
        "landmarks_sha256": hashlib.sha256(np.ascontiguousarray(frames).tobytes()).hexdigest(),
        "retargeter": "synteleop.vector_retarget.VectorRetargeter, synteleop/config/retarget_vector.yaml",
        "retargeter_config": config,
        "command": "python -m synteleop.tools.allegro_synergies_tool --landmarks /tmp/video_landmarks.npz",
        "fit": "synteleop.synergies.fit_synergies(center=True)",
        "frames_rejected_invalid": rejected,
    }
    basis = fit_synergies(postures, ALLEGRO_JOINT_NAMES, center=True, provenance=provenance)
    basis.save(args.out)
    cumulative = np.cumsum(basis.vaf)
    print(f"{len(frames)} frames ({rejected} rejected as NaN/inf or a degenerate hand and skipped) -> {args.out}")
    print("VAF of synergies 1-4: " + ", ".join(f"{v:.3f}" for v in basis.vaf[:4]))
    print("cumulative: " + ", ".join(f"{v:.3f}" for v in cumulative[:4]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
