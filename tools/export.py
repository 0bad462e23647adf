"""`synteleop export LOG... --out DIR [--fps 20] [--task TEXT] [--sim-config FILE]`: LCM logs -> LeRobot v3.0.

Format: the LeRobot dataset layout, codebase version v3.0 (Hugging Face
LeRobot 0.4 and newer load it with `LeRobotDataset(repo_id, root=DIR)`), in
the files and Parquet schemas that LeRobot's own writer produces
(`tests/lerobot_reference/` is such a dataset, written by LeRobot 0.7.1 from
our frames; `tests/test_export_schema.py` compares with it; LeRobot 0.4.4
loads it too). One log is one episode. Layout:

    DIR/meta/info.json                         codebase_version "v3.0", fps (int), features {name: dtype, shape,
                                               names}, totals, path templates
    DIR/meta/stats.json                        per feature over all frames: min, max, mean, std, count,
                                               q01, q10, q50, q90, q99 (float64, bools as 0/1; quantiles
                                               exact, numpy's linear rule, where LeRobot interpolates a
                                               histogram)
    DIR/meta/tasks.parquet                     task_index, the task text as the (pandas) index
    DIR/meta/episodes/chunk-000/file-000.parquet  per episode: index, tasks, length, where its frames are,
                                               the same stats per episode (stats/FEATURE/STAT), and ours:
                                               success (bool, null when not judged), synteleop (JSON text:
                                               source log, sha256, basis id, k, config, problems, ...)
    DIR/data/chunk-000/file-000.parquet        the frames of consecutive episodes (a new file past 100 MB,
                                               1000 files a chunk)

Frame columns (one row per frame at `fps`):
    observation.state                 float64[23]  measured joint positions [rad], iiwa_joint_1..7, joint_0..15
    observation.velocity              float64[23]  measured joint velocities [rad/s], same order
    observation.object_pose           float64[7n]  per object x, y, z [m] in W, qw, qx, qy, qz
    observation.synergy_coefficients  float64[K]   SYNERGY_STATE coefficients (K = the largest count logged)
    observation.hand_angles           float64[20]  HAND_ANGLES [rad]
    action                            float64[23]  commanded joint positions [rad]: IIWA_COMMAND, ALLEGRO_COMMAND
    valid.FEATURE                     bool, the shape of FEATURE, for each of the six above
    next.done bool (last frame), log_utime int64 (the frame's log time [us])
    timestamp float32 [s], frame_index, episode_index, index, task_index int64 (LeRobot's columns)
A feature of width 1 is a scalar column (shape [1] in info.json, as LeRobot
writes it); a feature of width 0 (no object, no synergy coefficient in any
log) is left out together with its valid.* feature.

Missing values: filled with 0.0, and `valid.FEATURE` is False there. Never
NaN: LeRobot reads NaN back as None, which a DataLoader cannot batch. A value
is missing where its stream is absent from the log (a hand-only log has no
robot state), before its stream's first message, beyond the k coefficients
of the current synergy condition (all of them at k = 0), where HAND_ANGLES
flags an angle invalid (tracking lost), or where the logged value is not
finite. Filled and flagged rather than left out: episodes of one dataset
share one schema, and a log with a stream beside one without must fit it.
The valid.* names start with neither `observation.` nor `action`, so LeRobot
does not hand them to a policy as state or action.

float64, not LeRobot's usual float32: the files hold the logged doubles bit
for bit (`load_dataset` below returns them so). LeRobot's own loader
(`LeRobotDataset.__getitem__`) turns them into float32 tensors.

Time alignment: frames at t_k = t_0 + k / fps on the log's event clock (the
logger's receive time; sim time for sim-time logs), t_0 the first time every
stream present has a message, until the last message; each stream's value is
its newest message at or before t_k (zero-order hold: what a policy could
have seen then).

Success label: the experiment's lift verdict, `synteleop.sim.measures.lifted`,
measured on the log itself by `synteleop.tools.trial_log` (the module that
also measures the experiment's live camera trials): each object's rise from
its first to its last OBJECT_STATE sample, and its distance to the palm
centre (from the logged IIWA_STATUS joints through the scene's plant,
`--sim-config`) on every sample from the palm's lowest point to the end (a
log does not say when the arm's rise began; its start is taken as the
palm's lowest point). True when an object is lifted. Null, with the reason
in the episode metadata's `success_criterion`, when the log has no
OBJECT_STATE or no IIWA_STATUS.

Cameras are not recorded: no image or video feature. A user who wants one
would add `observation.images.meshcat` (rendered Meshcat frames of the scene,
LeRobot dtype "video").
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from synteleop.channels import Channels
from synteleop.synergies import PROJECTION_MODES

from .logio import Decoder, channel_stream, read_log

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "kuka_iiwa14_allegro_right"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILE_SIZE_MB = 100  # a data file is closed past this size
VIDEO_FILE_SIZE_MB = 200  # in info.json only (no videos)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
VALID_PREFIX = "valid."
DEFAULT_FPS = 20
PYPROJECT_LINE = '"pyarrow>=15,<22",  # synteleop export (LeRobot v3.0 Parquet); 22+ needs numpy 2'

VECTOR_FEATURES = ("observation.state", "observation.velocity", "observation.object_pose",
                   "observation.synergy_coefficients", "observation.hand_angles", "action")  # fmt: skip
# Our scalar columns, then LeRobot's (appended by its writer in this order).
EXTRA_SCALARS = {"next.done": "bool", "log_utime": "int64"}
DEFAULT_SCALARS = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64", "index": "int64",
                   "task_index": "int64"}  # fmt: skip
# The log's channels, by their default names (synteleop.channels).
C = Channels()
CHANNELS = (C.iiwa_status, C.allegro_status, C.iiwa_command, C.allegro_command, C.object_state, C.synergy_state,
            C.hand_angles)  # fmt: skip


def _joint_names():
    from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES

    return list(IIWA_JOINT_NAMES), list(ALLEGRO_JOINT_NAMES)


def require_pyarrow():
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError as exc:
        raise RuntimeError(
            f"synteleop export needs pyarrow; add to pyproject.toml dependencies: {PYPROJECT_LINE}"
        ) from exc


@dataclasses.dataclass
class Episode:
    """One log's frames: columns (values with missing entries 0.0, valid.* masks, scalars), names, metadata."""

    columns: dict[str, np.ndarray]  # name -> (n,) or (n, width)
    names: dict[str, list[str]]  # feature -> element names
    meta: dict


def _hold(times: np.ndarray, values: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Newest value at or before each frame time (NaN before the first)."""
    out = np.full((len(frames), values.shape[1]), np.nan)
    if len(times) == 0:
        return out
    idx = np.searchsorted(times, frames, side="right") - 1
    ok = idx >= 0
    out[ok] = values[idx[ok]]
    return out


def _object_names(obj_msgs) -> list[str]:
    return list(obj_msgs[0].name) if obj_msgs else []


def _frame_times(s: dict, fps: int, path) -> np.ndarray:
    """Frame times [us]: from the first time every present stream has a message to the last message."""
    present = [c for c, (t, _) in s.items() if len(t)]
    if not present:
        raise ValueError(f"{path}: none of the exported channels ({sorted(s)}) is in the log")
    t0 = max(int(s[c][0][0]) for c in present)
    t1 = max(int(s[c][0][-1]) for c in present)
    n = int(np.floor((t1 - t0) * 1e-6 * fps + 1e-9)) + 1
    return t0 + np.round(np.arange(n) * 1e6 / fps).astype(np.int64)


def _raw_features(s: dict, frames: np.ndarray, synergy_width: int, object_names: list[str]) -> dict:
    """The six vector features with NaN where a value is missing."""

    def vec(channel, fn, width):
        t, msgs = s[channel]
        values = np.array([fn(m) for m in msgs], dtype=float).reshape(len(msgs), width)
        return _hold(t, values, frames)

    def pose(m):
        row = []
        for name in object_names:
            if name in m.name:
                i = list(m.name).index(name)
                row += list(m.position[i]) + list(m.quaternion[i])
            else:
                row += [np.nan] * 7
        return row

    def coeffs(m):
        row = [np.nan] * synergy_width
        count = min(synergy_width, m.num_coefficients)
        row[:count] = list(m.coefficients)[:count]
        return row

    def angles(m):
        return [a if ok else np.nan for a, ok in zip(m.angles, m.valid, strict=True)]

    def joints(arm, hand, field):
        return np.hstack([vec(arm, lambda m: getattr(m, field), 7), vec(hand, lambda m: getattr(m, field), 16)])

    return {
        "observation.state": joints(C.iiwa_status, C.allegro_status, "joint_position_measured"),
        "observation.velocity": joints(C.iiwa_status, C.allegro_status, "joint_velocity_estimated"),
        "observation.object_pose": vec(C.object_state, pose, 7 * len(object_names)),
        "observation.synergy_coefficients": vec(C.synergy_state, coeffs, synergy_width),
        "observation.hand_angles": vec(C.hand_angles, angles, 20),
        "action": joints(C.iiwa_command, C.allegro_command, "joint_position"),
    }


def build_episode(
    path, *, fps: int = DEFAULT_FPS, synergy_width: int | None = None, object_names=None, sim_config=None
) -> Episode:
    """One log -> frames at fps [Hz] (see the module docstring); sim_config: the scene, for the palm."""
    events, report = read_log(path)
    events = sorted(events, key=lambda e: e.timestamp)  # stable: file order among equal times
    decoder = Decoder()
    iiwa_names, allegro_names = _joint_names()
    from synteleop.joints import HUMAN_JOINT_NAMES

    s = {c: channel_stream(events, decoder, c) for c in CHANNELS}
    frames = _frame_times(s, fps, path)
    n = len(frames)
    syn_msgs = s[C.synergy_state][1]
    width = max([m.num_coefficients for m in syn_msgs] + [0]) if synergy_width is None else synergy_width
    objects = _object_names(s[C.object_state][1]) if object_names is None else list(object_names)
    raw = _raw_features(s, frames, width, objects)

    columns = {}
    for name, values in raw.items():
        valid = np.isfinite(values)
        columns[name] = np.where(valid, values, 0.0)
        columns[VALID_PREFIX + name] = valid
    done = np.zeros(n, dtype=bool)
    done[-1] = True
    columns.update({"next.done": done, "log_utime": frames, "timestamp": (np.arange(n) / fps).astype(np.float32),
                    "frame_index": np.arange(n, dtype=np.int64)})  # fmt: skip
    names = {
        "observation.state": iiwa_names + allegro_names,
        "observation.velocity": iiwa_names + allegro_names,
        "observation.object_pose": [f"{o}.{c}" for o in objects for c in ("x", "y", "z", "qw", "qx", "qy", "qz")],
        "observation.synergy_coefficients": [f"synergy_{k + 1}" for k in range(width)],
        "observation.hand_angles": list(HUMAN_JOINT_NAMES),
        "action": iiwa_names + allegro_names,
    }
    names.update({VALID_PREFIX + k: v for k, v in names.items()})
    present = [c for c in CHANNELS if len(s[c][0])]
    meta = {
        "source_log": Path(path).name,
        "source_sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest(),
        "start_log_utime": int(frames[0]),
        "basis_id": sorted({m.basis_id for m in syn_msgs}),
        "synergy_k": sorted({int(m.k) for m in syn_msgs}),
        "projection": sorted({PROJECTION_MODES[m.projection] for m in syn_msgs}),
        **lift_label(path, objects, sim_config),
        "channels_missing": sorted(set(CHANNELS) - set(present)),
        "messages": {c: len(s[c][0]) for c in present},
        # HAND_ANGLES messages the service sent without angles (its landmarks were lost or unusable).
        "hand_angles_invalid": sum(not all(m.valid) for m in s[C.hand_angles][1]),
        "problems": report.problems() + decoder.stats.problems(),
    }
    return Episode(columns, names, meta)


# Success label ------------------------------------------------------------------------------


def lift_label(path, objects: list[str], sim_config=None, hand_pose=None) -> dict:
    """`success` (the experiment's lift verdict for any object, or None), each object's rise [m] and the
    criterion used: synteleop.tools.trial_log on the log itself (every OBJECT_STATE sample, the palm from
    IIWA_STATUS, the rise from the palm's lowest point); sim_config: the scene's YAML path (None: default)."""
    from synteleop.sim import measures
    from synteleop.sim.config import load_sim_config

    from .trial_log import TrialLogError, measure, robot_hand_pose

    if not objects:
        missing = f"not judged: no {C.object_state} in the log"
        return {"success": None, "success_criterion": missing, "lift_height_m": {}}
    config = load_sim_config(sim_config)
    hand_pose = hand_pose or robot_hand_pose(config)  # one plant for every object of the log
    try:
        verdicts = {name: measure([path], config, None, object_name=name, hand_pose=hand_pose) for name in objects}
    except TrialLogError as exc:
        return {"success": None, "success_criterion": f"not judged: {exc}", "lift_height_m": {}}
    criterion = (f"synteleop.sim.measures.lifted: final rise > {measures.LIFT_MIN_RISE_M} m and within "
                 f"{measures.HOLD_MAX_PALM_DISTANCE_M} m of the palm centre on every {C.object_state} sample from the "
                 f"palm's lowest point to the end (palm from {C.iiwa_status} through the scene's plant)")  # fmt: skip
    return {"success": any(v["lifted"] for v in verdicts.values()), "success_criterion": criterion,
            "lift_height_m": {name: v["lift_height_m"] for name, v in verdicts.items()}}  # fmt: skip


# Writing ------------------------------------------------------------------------------------


def _shape(values: np.ndarray) -> list[int]:
    return [1] if values.ndim == 1 else [int(values.shape[1])]


def feature_spec(episode: Episode) -> dict:
    """info.json's features, in column order; width-0 features left out."""
    spec = {}
    for name in VECTOR_FEATURES + tuple(VALID_PREFIX + n for n in VECTOR_FEATURES):
        values = episode.columns[name]
        if values.shape[1] == 0:
            continue
        spec[name] = {"dtype": "bool" if values.dtype == bool else "float64", "shape": _shape(values),
                      "names": episode.names[name]}  # fmt: skip
    for name, dtype in {**EXTRA_SCALARS, **DEFAULT_SCALARS}.items():
        spec[name] = {"dtype": dtype, "shape": [1], "names": None}
    return spec


def _arrow_column(values: np.ndarray, dtype: str):
    """A scalar column for width 1, else fixed_size_list (what LeRobot's writer stores)."""
    import pyarrow as pa

    values = np.ascontiguousarray(values, dtype=np.dtype(dtype))
    if values.ndim == 2 and values.shape[1] == 1:
        values = values[:, 0]
    if values.ndim == 1:
        return pa.array(values)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def _hf_feature(feature: dict) -> dict:
    """The Hugging Face `datasets` type of a feature (the schema metadata LeRobot's writer leaves)."""
    value = {"dtype": feature["dtype"], "_type": "Value"}
    if feature["shape"] == [1]:
        return value
    return {"feature": value, "length": feature["shape"][0], "_type": "List"}


def _data_table(columns: dict, features: dict):
    import pyarrow as pa

    arrays = [_arrow_column(columns[name], f["dtype"]) for name, f in features.items()]
    table = pa.Table.from_arrays(arrays, names=list(features))
    hf = {"info": {"features": {name: _hf_feature(f) for name, f in features.items()}}}
    return table.replace_schema_metadata({"huggingface": json.dumps(hf)})


def _stats(values: np.ndarray) -> dict:
    """LeRobot's stats of one feature over frames, in float64 (bool as 0/1), and count [frames]."""
    f = values.reshape(len(values), -1).astype(np.float64)
    out = {"min": f.min(axis=0), "max": f.max(axis=0), "mean": f.mean(axis=0), "std": f.std(axis=0),
           "count": np.array([len(f)], dtype=np.int64)}  # fmt: skip
    out.update({key: np.quantile(f, q, axis=0) for key, q in QUANTILES.items()})
    return out


def _episode_columns(episode: Episode, ep_index: int, start: int) -> dict:
    n = len(episode.columns["frame_index"])
    return {**episode.columns, "episode_index": np.full(n, ep_index, dtype=np.int64),
            "index": np.arange(start, start + n, dtype=np.int64), "task_index": np.zeros(n, dtype=np.int64)}  # fmt: skip


def _episodes_table(rows: list[dict], features):
    """meta/episodes: LeRobot's columns (stats flattened as stats/FEATURE/STAT), then success and synteleop."""
    import pyarrow as pa

    cols = {k: [r[k] for r in rows] for k in ("episode_index", "tasks", "length", "data/chunk_index",
                                               "data/file_index", "dataset_from_index", "dataset_to_index")}  # fmt: skip
    types = {"tasks": pa.list_(pa.string())}
    for name in features:
        for stat in ("min", "max", "mean", "std", "count", *QUANTILES):
            key = f"stats/{name}/{stat}"
            cols[key] = [r["stats"][name][stat].tolist() for r in rows]
            types[key] = pa.list_(pa.int64() if stat == "count" else pa.float64())
    cols.update({"meta/episodes/chunk_index": [0] * len(rows), "meta/episodes/file_index": [0] * len(rows),
                 "success": [r["success"] for r in rows], "synteleop": [json.dumps(r["synteleop"]) for r in rows]})  # fmt: skip
    types.update({"success": pa.bool_(), "synteleop": pa.string()})
    return pa.table({k: pa.array(v, type=types.get(k, pa.int64())) for k, v in cols.items()})


def _tasks_table(tasks: list[str]):
    """meta/tasks.parquet as pandas writes LeRobot's task table: task_index, the task text as the index `task`."""
    import pyarrow as pa

    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "str",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "object",
                     "numpy_type": "str", "metadata": None}],
        "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__},
    }  # fmt: skip
    table = pa.table({"task_index": pa.array(range(len(tasks)), type=pa.int64()),
                      "task": pa.array(tasks, type=pa.large_string())})  # fmt: skip
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})


def _write_parquet(table, out_dir: Path, template: str, file_number: int) -> tuple[int, int]:
    """Write to the file_number-th file of template; returns (chunk_index, file_index)."""
    import pyarrow.parquet as pq

    chunk, file = divmod(file_number, CHUNKS_SIZE)
    path = out_dir / template.format(chunk_index=chunk, file_index=file)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)
    return chunk, file


def shared_shapes(logs) -> tuple[int, list[str]]:
    """(synergy width, object names) every episode shares: the widest and all objects, in first-seen order."""
    width, objects = 0, []
    decoder = Decoder()
    for path in logs:
        events, _ = read_log(path)
        width = max([width] + [m.num_coefficients for m in channel_stream(events, decoder, C.synergy_state)[1]])
        objects += [o for o in _object_names(channel_stream(events, decoder, C.object_state)[1]) if o not in objects]
    return width, objects


def _write_frames(episodes: list[Episode], features: dict, out_dir: Path, task: str, config: dict) -> list[dict]:
    """The data files (episodes in order, a new file past DATA_FILE_SIZE_MB); returns the episode rows."""
    import pyarrow as pa

    rows, pending, file_number, start = [], [], 0, 0
    for ep_index, episode in enumerate(episodes):
        columns = _episode_columns(episode, ep_index, start)
        n = len(columns["frame_index"])
        pending.append(_data_table(columns, features))
        chunk, file = divmod(file_number, CHUNKS_SIZE)
        rows.append({"episode_index": ep_index, "tasks": [task], "length": n, "data/chunk_index": chunk,
                     "data/file_index": file, "dataset_from_index": start, "dataset_to_index": start + n,
                     "stats": {name: _stats(columns[name]) for name in features}, "columns": columns,
                     "success": episode.meta["success"], "synteleop": dict(episode.meta, config=config)})  # fmt: skip
        start += n
        if sum(t.nbytes for t in pending) > DATA_FILE_SIZE_MB * 1e6 or ep_index == len(episodes) - 1:
            _write_parquet(pa.concat_tables(pending), out_dir, DATA_PATH, file_number)
            pending, file_number = [], file_number + 1
    return rows


def _info(episodes: int, frames: int, fps: int, features: dict) -> dict:
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": ROBOT_TYPE,
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
        "fps": fps,
        "splits": {"train": f"0:{episodes}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": features,
    }


def export_logs(
    logs,
    out_dir,
    *,
    fps: int = DEFAULT_FPS,
    task: str = "teleoperated grasp",
    config: dict | None = None,
    sim_config=None,
) -> dict:
    """Write the dataset into a new or empty out_dir (see the module docstring); returns info.json's content."""
    require_pyarrow()
    import pyarrow.parquet as pq

    if int(fps) != fps or fps <= 0:
        raise ValueError(f"fps must be a positive integer (LeRobot v3.0), got {fps}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir} is a file, not a folder for the dataset")
    if out_dir.exists() and any(out_dir.iterdir()):
        raise ValueError(f"{out_dir} is not empty (an export writes a whole dataset)")
    width, objects = shared_shapes(logs)
    episodes = [build_episode(p, fps=int(fps), synergy_width=width, object_names=objects, sim_config=sim_config)
                for p in logs]  # fmt: skip
    features = feature_spec(episodes[0])
    rows = _write_frames(episodes, features, out_dir, task, config or {})
    _write_parquet(_episodes_table(rows, features), out_dir, EPISODES_PATH, 0)
    pq.write_table(_tasks_table([task]), out_dir / TASKS_PATH)
    stats = {name: _stats(np.concatenate([r["columns"][name] for r in rows])) for name in features}
    (out_dir / STATS_PATH).write_text(json.dumps({k: {s: v.tolist() for s, v in d.items()} for k, d in stats.items()},
                                                 indent=4) + "\n")  # fmt: skip
    info = _info(len(rows), rows[-1]["dataset_to_index"], int(fps), features)
    (out_dir / INFO_PATH).write_text(json.dumps(info, indent=4) + "\n")
    return info


# Loader --------------------------------------------------------------------------------------


@dataclasses.dataclass
class Dataset:
    """A dataset written by export_logs (LeRobot v3.0 layout, no videos), read with pyarrow only."""

    root: Path
    info: dict
    tasks: list[dict]  # [{"task_index", "task"}]
    episodes: list[dict]  # rows of meta/episodes without the stats columns; synteleop parsed from JSON

    def episode(self, index: int) -> dict[str, np.ndarray]:
        """Column name -> numpy array ((n,) for scalars, (n, width) for vector features)."""
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        row = self.episodes[index]
        path = self.root / self.info["data_path"].format(chunk_index=row["data/chunk_index"],
                                                         file_index=row["data/file_index"])  # fmt: skip
        table = pq.read_table(path)
        table = table.filter(pc.equal(table.column("episode_index"), index))
        out = {}
        for name in table.column_names:
            column = table.column(name).combine_chunks()
            shape = self.info["features"][name]["shape"]
            if shape == [1]:
                out[name] = column.to_numpy(zero_copy_only=False)
            else:
                out[name] = column.flatten().to_numpy(zero_copy_only=False).reshape(len(column), shape[0])
        return out


def load_dataset(root) -> Dataset:
    """Read info.json, the tasks and the episodes table of an export."""
    require_pyarrow()
    import pyarrow.parquet as pq

    root = Path(root)
    info = json.loads((root / INFO_PATH).read_text())
    tasks = pq.read_table(root / TASKS_PATH).to_pydict()
    tasks = [{"task_index": i, "task": t} for i, t in zip(tasks["task_index"], tasks["task"], strict=True)]
    episodes = []
    for path in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        table = pq.read_table(path)
        table = table.select([c for c in table.column_names if not c.startswith("stats/")])
        episodes += table.to_pylist()
    for row in episodes:
        row["synteleop"] = json.loads(row["synteleop"])
    return Dataset(root, info, tasks, sorted(episodes, key=lambda r: r["episode_index"]))


# CLI ------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOG", help="LCM logs, one episode each")
    parser.add_argument("--out", required=True, help="dataset folder (LeRobot v3.0 layout)")
    parser.add_argument("--fps", type=int, default=DEFAULT_FPS, help="frame rate of the aligned episodes [Hz]")
    parser.add_argument("--task", default="teleoperated grasp", help="task description (meta/tasks.parquet)")
    parser.add_argument("--retarget-config", help="retargeting config YAML used for the logs (stored in the metadata)")
    parser.add_argument("--sim-config", help="simulation config YAML of the logs (the plant for the palm position, "
                        "and stored in the metadata; default sim/scene.yaml)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    try:
        config = {}
        for key, value in (("retarget_config", args.retarget_config), ("sim_config", args.sim_config)):
            if value:
                config[key] = {"file": str(value), "text": Path(value).read_text()}
        missing = [str(p) for p in args.logs if not Path(p).is_file()]
        if missing:
            raise ValueError(f"no such log: {', '.join(missing)}")
        info = export_logs(args.logs, args.out, fps=args.fps, task=args.task, config=config,
                           sim_config=args.sim_config)  # fmt: skip
    except (RuntimeError, ValueError, OSError) as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}: {info['total_episodes']} episodes, {info['total_frames']} frames at {info['fps']} Hz "
          f"(LeRobot {CODEBASE_VERSION} layout)")  # fmt: skip
    for name, feature in info["features"].items():
        print(f"  {name}: {feature['dtype']}{feature['shape']}")
    return 0
