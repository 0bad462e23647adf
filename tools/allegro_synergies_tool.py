"""Fit the Allegro synergy basis (synteleop/data/allegro_synergies.json) from retargeted real-video postures.

    python -m synteleop.tools.allegro_synergies_tool [--landmarks LANDMARKS.npz] [--out PATH]

The real video's MediaPipe world landmarks (an npz of `synteleop angles VIDEO
--save-landmarks`, else tracked from ../shared/media/human_hand_video.mp4) are
retargeted frame by frame with the packaged joint-space `vector` retargeter
(synteleop/config/retarget_vector.yaml); the 16 Allegro joint angles of all
detected frames are fitted by mean-centred SVD (`synergies.fit_synergies`).
The basis is what `VectorRetargeter` searches when `synergies = k > 0`
(q = mean + V_k c). Regenerate the committed file with

    synteleop angles ../shared/media/human_hand_video.mp4 --save-landmarks /tmp/video_landmarks.npz
    python -m synteleop.tools.allegro_synergies_tool --landmarks /tmp/video_landmarks.npz
"""

import argparse
import dataclasses
import hashlib
from pathlib import Path

import numpy as np

from synteleop.allegro_map import ALLEGRO_JOINT_NAMES
from synteleop.synergies import fit_synergies
from synteleop.vector_retarget import VectorRetargeter, load_retarget_config, read_allegro_chains

DEFAULT_OUT = Path(__file__).resolve().parent.parent / "synteleop" / "data" / "allegro_synergies.json"


def retarget_frames(frames_world: np.ndarray) -> np.ndarray:
    """Allegro postures (n, 16) [rad] of the packaged joint-space vector retargeter over consecutive frames."""
    config = dataclasses.replace(load_retarget_config(None, "vector"), synergies=0)
    chains = read_allegro_chains()
    retargeter = VectorRetargeter(config, chains.lower, chains.upper, chains=chains)
    return np.array([retargeter(f, "right") for f in frames_world])


def main(argv: list[str] | None = None) -> int:
    from synteleop.tools.retarget_bench import load_frames

    parser = argparse.ArgumentParser(prog="allegro_synergies_tool", description=__doc__.splitlines()[0])
    parser.add_argument("--landmarks", help="npz of world landmarks (synteleop angles --save-landmarks)")
    parser.add_argument("--out", default=str(DEFAULT_OUT))
    args = parser.parse_args(argv)
    frames = load_frames(args.landmarks)
    postures = retarget_frames(frames)
    config = dataclasses.asdict(load_retarget_config(None, "vector"))
    provenance = {
        "name": "allegro_vector_real_video",
        "source": "human_hand_video.mp4 (../shared/media), MediaPipe world landmarks of the detected frames",
        "landmarks_sha256": hashlib.sha256(np.ascontiguousarray(frames).tobytes()).hexdigest(),
        "retargeter": "synteleop.vector_retarget.VectorRetargeter, synteleop/config/retarget_vector.yaml",
        "retargeter_config": config,
        "command": "python -m synteleop.tools.allegro_synergies_tool --landmarks /tmp/video_landmarks.npz",
        "fit": "synteleop.synergies.fit_synergies(center=True)",
    }
    basis = fit_synergies(postures, ALLEGRO_JOINT_NAMES, center=True, provenance=provenance)
    basis.save(args.out)
    cumulative = np.cumsum(basis.vaf)
    print(f"{len(frames)} frames -> {args.out}")
    print("VAF of synergies 1-4: " + ", ".join(f"{v:.3f}" for v in basis.vaf[:4]))
    print("cumulative: " + ", ".join(f"{v:.3f}" for v in cumulative[:4]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
