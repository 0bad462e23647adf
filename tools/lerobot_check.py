"""Load exported datasets with LeRobot itself: `python tools/lerobot_check.py DATASET...` (run by `make lerobot-check`).

Runs in a venv that has LeRobot (not .venv: it imports only LeRobot, torch and
the standard library, never synteleop). For each dataset folder: builds
`LeRobotDataset(repo_id, root=DIR)` with `delta_timestamps` on the action (this
frame and the next DELTA_STEPS) and the state (the previous frame and this one),
iterates a whole epoch of a torch DataLoader, and prints the frame and episode
counts and one batch's keys, shapes and dtypes; then checks that LeRobot's
action and state of the first frame are the float32 of the file's float64
values. Exits non-zero on any failure.
"""

from __future__ import annotations

import sys
from importlib.metadata import version
from pathlib import Path

BATCH_SIZE = 8
DELTA_STEPS = 3  # future action steps in the window


def check(root: Path) -> None:
    """Load one dataset, iterate one DataLoader epoch, print what a user sees."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id=f"local/{root.name}", root=root)
    dt = 1.0 / meta.fps
    delta = {"action": [k * dt for k in range(DELTA_STEPS + 1)], "observation.state": [-dt, 0.0]}
    dataset = LeRobotDataset(repo_id=f"local/{root.name}", root=root, delta_timestamps=delta)
    loader = torch.utils.data.DataLoader(dataset, batch_size=BATCH_SIZE, shuffle=False)
    batches = 0
    for batch in loader:
        if batches == 0:
            first = batch
        batches += 1
    print(f"{root.name}: {dataset.num_frames} frames, {dataset.num_episodes} episodes, fps {meta.fps}, "
          f"{batches} batches of {BATCH_SIZE}")  # fmt: skip
    print(f"  success per episode: {list(meta.episodes['success'])}")
    _check_values(root, dataset)
    for key, value in first.items():
        if isinstance(value, torch.Tensor):
            print(f"  {key}: {tuple(value.shape)} {str(value.dtype).removeprefix('torch.')}")
        else:
            print(f"  {key}: {type(value).__name__} of {len(value)}")


def _check_values(root: Path, dataset) -> None:
    """LeRobot's frame 0 (action, state) == float32 of the Parquet file's float64 values of that frame."""
    import numpy as np
    import pyarrow.parquet as pq

    table = pq.read_table(next(iter(sorted(root.glob("data/chunk-*/file-*.parquet")))))
    item = dataset[0]
    for key in ("action", "observation.state"):
        stored = np.asarray(table.column(key)[0].as_py())
        loaded = item[key][-1 if key == "observation.state" else 0].numpy()
        if stored.dtype != np.float64 or not np.array_equal(loaded, stored.astype(np.float32)):
            raise SystemExit(f"{root.name}: {key} of frame 0 is not the float32 of the stored float64 values")
    print(f"  frame 0: action and observation.state are the float32 of the stored float64 values ({loaded.dtype})")


def main(argv: list[str]) -> int:
    print(f"python {sys.version.split()[0]}, lerobot {version('lerobot')}, torch {version('torch')}, "
          f"datasets {version('datasets')}")  # fmt: skip
    for root in argv:
        check(Path(root).resolve())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
