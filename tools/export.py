"""`synteleop export LOG... --out DIR [--fps 20] [--task TEXT]`: LCM logs -> a demonstration dataset.

Format: the LeRobot dataset layout, codebase version v2.1 (Hugging Face
LeRobot; also what GR00T and many imitation-learning tools read): one Parquet
file per episode plus JSON metadata. Chosen because it is the layout the
behaviour-cloning community loads directly (`LeRobotDataset(root=DIR)` in
lerobot <= 0.3, lerobot's own converter brings v2.1 to v3.0), Parquet is
columnar, typed and readable from any language, and one episode per file
maps one log to one file. Layout:

    DIR/meta/info.json             codebase_version, fps, robot_type, features {name: dtype, shape, names}, paths
    DIR/meta/tasks.jsonl           {"task_index": 0, "task": "..."}
    DIR/meta/episodes.jsonl        {"episode_index", "tasks", "length", "synteleop": {source log, sha256,
                                    basis_id, synergy k, success label, lift height, config, problems}}
    DIR/meta/episodes_stats.jsonl  per episode and feature: min, max, mean, std, count (NaN ignored)
    DIR/data/chunk-000/episode_000000.parquet

Columns of an episode (one row per frame at `fps`):
    observation.state                 float64[23]  measured joint positions [rad], iiwa_joint_1..7, joint_0..15
    observation.velocity              float64[23]  measured joint velocities [rad/s], same order
    observation.object_pose           float64[7n]  per object x, y, z [m] in W, qw, qx, qy, qz
    observation.synergy_coefficients  float64[K]   SYNERGY_STATE coefficients (NaN beyond the current k / untracked)
    observation.hand_angles           float64[20]  HAND_ANGLES [rad] (NaN where not valid)
    action                            float64[23]  commanded joint positions [rad]: IIWA_COMMAND, ALLEGRO_COMMAND
    timestamp float32, frame_index, episode_index, index, task_index int64, next.done bool (LeRobot's columns)
    log_utime int64                   the log event time of the frame [us]

float64, not LeRobot's usual float32: the values are the logged doubles,
bit for bit (cast on load if a model wants float32).

Time alignment: frames at t_k = t_0 + k / fps on the log's event clock (the
logger's receive time; sim time for sim-time logs), t_0 the first time every
stream present has a message, until the last message; each stream's value is
its newest message at or before t_k (zero-order hold: what a policy could
have seen then). A stream absent from the log is NaN throughout (and listed
in the episode metadata).

Success label: with OBJECT_STATE in the log, `success` = an object rose more
than 0.1 m from its first to its last sample (the lift criterion of the
scripted trials, without the palm-distance part); else null.

Needs pyarrow (not a base dependency; the command says so when it is absent).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from .logio import Decoder, read_log

CODEBASE_VERSION = "v2.1"
ROBOT_TYPE = "kuka_iiwa14_allegro_right"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
LIFT_THRESHOLD_M = 0.1
PYPROJECT_LINE = '"pyarrow>=15,<22",  # synteleop export (LeRobot v2.1 Parquet); 22+ needs numpy 2'


def _joint_names():
    from synteleop.sim.scene import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES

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
    columns: dict[str, np.ndarray]  # name -> (n,) or (n, width)
    names: dict[str, list[str]]  # feature -> element names
    meta: dict


def _stream(events, decoder, channel):
    """(event timestamps [us], messages) of a channel."""
    times, msgs = [], []
    for event in events:
        if event.channel == channel:
            msg = decoder.decode(event)
            if msg is not None:
                times.append(event.timestamp)
                msgs.append(msg)
    return np.array(times, dtype=np.int64), msgs


def _hold(times: np.ndarray, values: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Newest value at or before each frame time (NaN before the first)."""
    out = np.full((len(frames), values.shape[1]), np.nan)
    if len(times) == 0:
        return out
    idx = np.searchsorted(times, frames, side="right") - 1
    ok = idx >= 0
    out[ok] = values[idx[ok]]
    return out


def build_episode(path, *, fps: float = 20.0, synergy_width: int | None = None, object_names=None) -> Episode:
    """One log -> frames at fps (see the module docstring)."""
    events, report = read_log(path)
    events = sorted(events, key=lambda e: e.timestamp)  # stable: file order among equal times
    decoder = Decoder()
    iiwa_names, allegro_names = _joint_names()
    from synteleop.joints import HUMAN_JOINT_NAMES

    s = {c: _stream(events, decoder, c) for c in ("IIWA_STATUS", "ALLEGRO_STATUS", "IIWA_COMMAND", "ALLEGRO_COMMAND",
                                                     "OBJECT_STATE", "SYNERGY_STATE", "HAND_ANGLES")}  # fmt: skip
    present = [c for c, (t, _) in s.items() if len(t)]
    if not present:
        raise ValueError(f"{path}: none of the exported channels ({sorted(s)}) is in the log")
    t0 = max(int(s[c][0][0]) for c in present)
    t1 = max(int(s[c][0][-1]) for c in present)
    n = int(np.floor((t1 - t0) * 1e-6 * fps + 1e-9)) + 1
    frames = t0 + np.round(np.arange(n) * 1e6 / fps).astype(np.int64)

    def vec(channel, fn, width):
        t, msgs = s[channel]
        values = np.array([fn(m) for m in msgs], dtype=float).reshape(len(msgs), width)
        return _hold(t, values, frames)

    state = np.hstack([vec("IIWA_STATUS", lambda m: m.joint_position_measured, 7),
                       vec("ALLEGRO_STATUS", lambda m: m.joint_position_measured, 16)])  # fmt: skip
    velocity = np.hstack([vec("IIWA_STATUS", lambda m: m.joint_velocity_estimated, 7),
                          vec("ALLEGRO_STATUS", lambda m: m.joint_velocity_estimated, 16)])  # fmt: skip
    action = np.hstack([vec("IIWA_COMMAND", lambda m: m.joint_position, 7),
                        vec("ALLEGRO_COMMAND", lambda m: m.joint_position, 16)])  # fmt: skip
    obj_msgs = s["OBJECT_STATE"][1]
    if object_names is None:
        object_names = list(obj_msgs[0].name) if obj_msgs else []

    def pose(m):
        row = []
        for name in object_names:
            if name in m.name:
                i = list(m.name).index(name)
                row += list(m.position[i]) + list(m.quaternion[i])
            else:
                row += [np.nan] * 7
        return row

    object_pose = vec("OBJECT_STATE", pose, 7 * len(object_names))
    syn_msgs = s["SYNERGY_STATE"][1]
    width = synergy_width or max([m.num_coefficients for m in syn_msgs] + [1])

    def coeffs(m):
        row = [np.nan] * width
        row[: min(width, m.num_coefficients)] = list(m.coefficients)[:width]
        return row

    synergy = vec("SYNERGY_STATE", coeffs, width)
    angles = vec("HAND_ANGLES", lambda m: [a if ok else np.nan for a, ok in zip(m.angles, m.valid, strict=True)], 20)

    columns = {
        "observation.state": state,
        "observation.velocity": velocity,
        "observation.object_pose": object_pose,
        "observation.synergy_coefficients": synergy,
        "observation.hand_angles": angles,
        "action": action,
        "timestamp": (np.arange(n) / fps).astype(np.float32),
        "frame_index": np.arange(n, dtype=np.int64),
        "log_utime": frames,
    }
    names = {
        "observation.state": iiwa_names + allegro_names,
        "observation.velocity": iiwa_names + allegro_names,
        "observation.object_pose": [f"{o}.{c}" for o in object_names for c in ("x", "y", "z", "qw", "qx", "qy", "qz")],
        "observation.synergy_coefficients": [f"synergy_{k + 1}" for k in range(width)],
        "observation.hand_angles": list(HUMAN_JOINT_NAMES),
        "action": iiwa_names + allegro_names,
    }

    success, lift = None, None
    if obj_msgs:
        rises = [obj_msgs[-1].position[i][2] - obj_msgs[0].position[i][2] for i in range(len(obj_msgs[0].name))]
        lift = float(max(rises))
        success = bool(lift > LIFT_THRESHOLD_M)
    data = Path(path).read_bytes()
    meta = {
        "source_log": Path(path).name,
        "source_sha256": hashlib.sha256(data).hexdigest(),
        "start_log_utime": int(t0),
        "basis_id": sorted({m.basis_id for m in syn_msgs}),
        "synergy_k": sorted({int(m.k) for m in syn_msgs}),
        "projection": sorted({"centred" if m.projection == 1 else "linear" for m in syn_msgs}),
        "success": success,
        "success_criterion": f"an object rose more than {LIFT_THRESHOLD_M} m (OBJECT_STATE first -> last)",
        "lift_height_m": lift,
        "channels_missing": sorted(set(s) - set(present)),
        "messages": {c: len(s[c][0]) for c in present},
        # HAND_ANGLES messages the service sent without angles (its landmarks were lost or unusable).
        "hand_angles_invalid": sum(not all(m.valid) for m in s["HAND_ANGLES"][1]),
        "problems": report.problems() + decoder.stats.problems(),
    }
    return Episode(columns, names, meta)


def _stats(values: np.ndarray) -> dict:
    a = np.asarray(values, dtype=float)
    a = a.reshape(len(a), -1)
    with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("ignore", RuntimeWarning)
        return {"min": np.nanmin(a, axis=0).tolist(), "max": np.nanmax(a, axis=0).tolist(),
                "mean": np.nanmean(a, axis=0).tolist(), "std": np.nanstd(a, axis=0).tolist(),
                "count": [int(len(a))]}  # fmt: skip


def _json_safe(obj):
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    return obj


VECTOR_FEATURES = ("observation.state", "observation.velocity", "observation.object_pose",
                   "observation.synergy_coefficients", "observation.hand_angles", "action")  # fmt: skip


def export_logs(
    logs, out_dir, *, fps: float = 20.0, task: str = "teleoperated grasp", config: dict | None = None
) -> dict:
    """Write the dataset; returns info.json's content."""
    require_pyarrow()
    import pyarrow as pa
    import pyarrow.parquet as pq

    out_dir = Path(out_dir)
    # First pass for the widths every episode must share (synergy coefficients, objects).
    probe = [build_episode(p, fps=fps) for p in logs]
    width = max(e.columns["observation.synergy_coefficients"].shape[1] for e in probe)
    objects = []
    for e in probe:
        for name in e.names["observation.object_pose"][::7]:
            obj = name.rsplit(".", 1)[0]
            if obj not in objects:
                objects.append(obj)
    episodes = [build_episode(p, fps=fps, synergy_width=width, object_names=objects) for p in logs]

    (out_dir / "meta").mkdir(parents=True, exist_ok=True)
    index = 0
    episode_lines, stats_lines = [], []
    for ep_index, episode in enumerate(episodes):
        cols = episode.columns
        n = len(cols["frame_index"])
        arrays, fields = [], []
        for name in VECTOR_FEATURES:
            values = np.ascontiguousarray(cols[name], dtype=np.float64)
            arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1]))
            fields.append(name)
        done = np.zeros(n, dtype=bool)
        done[-1] = True
        scalars = {
            "timestamp": pa.array(cols["timestamp"], type=pa.float32()),
            "frame_index": pa.array(cols["frame_index"], type=pa.int64()),
            "episode_index": pa.array(np.full(n, ep_index), type=pa.int64()),
            "index": pa.array(np.arange(index, index + n), type=pa.int64()),
            "task_index": pa.array(np.zeros(n, dtype=np.int64), type=pa.int64()),
            "next.done": pa.array(done, type=pa.bool_()),
            "log_utime": pa.array(cols["log_utime"], type=pa.int64()),
        }
        table = pa.Table.from_arrays(arrays + list(scalars.values()), names=fields + list(scalars))
        path = out_dir / DATA_PATH.format(episode_chunk=ep_index // CHUNKS_SIZE, episode_index=ep_index)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        meta = dict(episode.meta, config=config or {})
        episode_lines.append({"episode_index": ep_index, "tasks": [task], "length": n, "synteleop": meta})
        stats = {name: _stats(cols[name]) for name in VECTOR_FEATURES + ("timestamp", "frame_index")}
        stats_lines.append({"episode_index": ep_index, "stats": stats})
        index += n

    names = episodes[0].names
    features = {name: {"dtype": "float64", "shape": [int(episodes[0].columns[name].shape[1])], "names": names[name]}
                for name in VECTOR_FEATURES}  # fmt: skip
    features.update({
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        "log_utime": {"dtype": "int64", "shape": [1], "names": None},
    })  # fmt: skip
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": ROBOT_TYPE,
        "total_episodes": len(episodes),
        "total_frames": index,
        "total_tasks": 1,
        "total_videos": 0,
        "total_chunks": (len(episodes) - 1) // CHUNKS_SIZE + 1,
        "chunks_size": CHUNKS_SIZE,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": features,
    }
    (out_dir / "meta" / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    (out_dir / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": task}) + "\n")
    (out_dir / "meta" / "episodes.jsonl").write_text("".join(json.dumps(_json_safe(e)) + "\n" for e in episode_lines))
    (out_dir / "meta" / "episodes_stats.jsonl").write_text(
        "".join(json.dumps(_json_safe(s)) + "\n" for s in stats_lines)
    )
    return info


# Loader --------------------------------------------------------------------------------------


@dataclasses.dataclass
class Dataset:
    """A dataset written by export_logs (any LeRobot v2.x layout without videos reads the same way)."""

    root: Path
    info: dict
    tasks: list[dict]
    episodes: list[dict]

    def episode(self, index: int) -> dict[str, np.ndarray]:
        """Column name -> numpy array ((n,) for scalars, (n, width) for vector features)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = self.root / self.info["data_path"].format(episode_chunk=index // self.info["chunks_size"],
                                                         episode_index=index)  # fmt: skip
        table = pq.read_table(path)
        out = {}
        for name in table.column_names:
            column = table.column(name).combine_chunks()
            shape = self.info["features"][name]["shape"]
            if pa.types.is_fixed_size_list(column.type) or pa.types.is_list(column.type):
                out[name] = column.flatten().to_numpy(zero_copy_only=False).reshape(len(column), shape[0])
            else:
                out[name] = column.to_numpy(zero_copy_only=False)
        return out


def load_dataset(root) -> Dataset:
    require_pyarrow()
    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())

    def jsonl(name):
        return [json.loads(line) for line in (root / "meta" / name).read_text().splitlines() if line.strip()]

    return Dataset(root, info, jsonl("tasks.jsonl"), jsonl("episodes.jsonl"))


# CLI ------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOG", help="LCM logs, one episode each")
    parser.add_argument("--out", required=True, help="dataset folder (LeRobot v2.1 layout)")
    parser.add_argument("--fps", type=float, default=20.0, help="frame rate of the aligned episodes [Hz]")
    parser.add_argument("--task", default="teleoperated grasp", help="task description (meta/tasks.jsonl)")
    parser.add_argument("--retarget-config", help="retargeting config YAML used for the logs (stored in the metadata)")
    parser.add_argument("--sim-config", help="simulation config YAML used for the logs (stored in the metadata)")


def run(args: argparse.Namespace) -> int:
    config = {}
    for key, value in (("retarget_config", args.retarget_config), ("sim_config", args.sim_config)):
        if value:
            config[key] = {"file": str(value), "text": Path(value).read_text()}
    try:
        info = export_logs(args.logs, args.out, fps=args.fps, task=args.task, config=config)
    except (RuntimeError, ValueError) as exc:
        print(f"export: {exc}")
        return 1
    print(f"wrote {args.out}: {info['total_episodes']} episodes, {info['total_frames']} frames at {info['fps']} Hz "
          f"(LeRobot {CODEBASE_VERSION} layout)")  # fmt: skip
    for name, feature in info["features"].items():
        print(f"  {name}: {feature['dtype']}{feature['shape']}")
    return 0
