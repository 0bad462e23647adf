"""The reference dataset of `tests/test_export_schema.py`: our frames, written by LeRobot's own writer.

Two steps in two venvs (`make lerobot-reference` runs both):

    .venv/bin/python tools/lerobot_reference.py frames --out FRAMES.npz       # synteleop: frames of golden logs
    LEROBOT_VENV/bin/python tools/lerobot_reference.py write FRAMES.npz --out tests/lerobot_reference

`frames` builds the episodes of the golden logs with synteleop's exporter
(`build_episode`, `feature_spec`) and keeps the first FRAMES_PER_EPISODE frames
of each; `write` feeds them to `LeRobotDataset.create` / `add_frame` /
`save_episode` / `finalize` (it imports only numpy and LeRobot). The result is
what LeRobot itself writes for our features; the test compares an export's
files and schemas with it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
LOGS = ("tests/golden/cube_grasp.lcmlog", "tests/golden/postures.lcmlog")
FRAMES_PER_EPISODE = 3
TASK = "teleoperated grasp"
# LeRobot's writer adds these itself (timestamp = frame_index / fps).
WRITER_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def dump_frames(out: Path) -> None:
    """Golden logs -> FRAMES.npz (episode e's feature f as `e/f`) and its features, fps, robot type, task."""
    from synteleop.tools import export

    width, objects = export.shared_shapes([REPO / p for p in LOGS])
    episodes = [export.build_episode(REPO / p, synergy_width=width, object_names=objects) for p in LOGS]
    features = {k: v for k, v in export.feature_spec(episodes[0]).items() if k not in WRITER_COLUMNS}
    arrays = {f"{e}/{name}": episode.columns[name][:FRAMES_PER_EPISODE]
              for e, episode in enumerate(episodes) for name in features}  # fmt: skip
    header = {"features": features, "fps": export.DEFAULT_FPS, "robot_type": export.ROBOT_TYPE, "task": TASK,
              "episodes": len(episodes)}  # fmt: skip
    np.savez(out, header=json.dumps(header), **arrays)


def write_reference(frames: Path, out: Path) -> None:
    """FRAMES.npz -> a dataset written by LeRobot's writer in `out` (replaced)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    data = np.load(frames)
    header = json.loads(str(data["header"]))
    features = {k: dict(v, shape=tuple(v["shape"])) for k, v in header["features"].items()}
    shutil.rmtree(out, ignore_errors=True)
    dataset = LeRobotDataset.create(repo_id="local/lerobot_reference", fps=header["fps"], features=features,
                                    root=out, robot_type=header["robot_type"], use_videos=False)  # fmt: skip
    for e in range(header["episodes"]):
        for k in range(FRAMES_PER_EPISODE):
            frame = {name: np.asarray(data[f"{e}/{name}"][k]).reshape(f["shape"]) for name, f in features.items()}
            dataset.add_frame({**frame, "task": header["task"]})
        dataset.save_episode()
    dataset.finalize()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="step", required=True)
    sub.add_parser("frames").add_argument("--out", required=True, type=Path)
    write = sub.add_parser("write")
    write.add_argument("frames", type=Path)
    write.add_argument("--out", required=True, type=Path)
    args = parser.parse_args(argv)
    if args.step == "frames":
        dump_frames(args.out)
    else:
        write_reference(args.frames, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
