"""The experiment's verdicts from a recorded trial log, for trials the experiment did not step itself.

A live (camera) trial runs as processes (`synteleop up --script trial`); its
log holds what the simulation published. From it this module measures what
`synteleop.tools.deterministic.run_trial` measures while it steps, with the same
definitions (`synteleop.sim.measures`):

- the object's height above its first OBJECT_STATE sample, per sample [m];
- the palm centre, by forward kinematics of the IIWA_STATUS joint positions
  on the robot-only plant, and its distance to the object [m];
- the rise starts `TrajectoryConfig.rise_start` seconds after the first
  IIWA_COMMAND (the scripted arm publishes trajectory(0) first), or, for a
  log whose arm was not scripted (sliders, a dataset to export), at the
  sample where the palm is lowest;
- grasped: the CONTACT_SUMMARY verdict for the object at the first sample at
  or after the rise start (None when the log has no contact summary);
- lifted: `measures.lifted` on the final rise and the distances through the rise.

Times are the log's event times (the logger's receive clock), in seconds from
the first OBJECT_STATE event.
"""

import dataclasses
from pathlib import Path

import numpy as np

from .logio import Decoder, channel_stream, read_log


class TrialLogError(ValueError):
    """A log that cannot give the verdict (a needed channel is missing); the message names it."""


@dataclasses.dataclass
class _Streams:
    """Decoded messages per channel, each a list of (event time [s], message)."""

    objects: list
    contacts: list
    status: list
    commands: list


def _streams(paths, lcm) -> _Streams:
    """The four streams, on the channels of the scene's LcmConfig `lcm`, over all files in event-time order."""
    events = sorted((e for path in paths for e in read_log(path)[0]), key=lambda e: e.timestamp)
    decoder = Decoder()

    def stream(channel: str) -> list:
        times, msgs = channel_stream(events, decoder, channel)
        return list(zip((times * 1e-6).tolist(), msgs, strict=True))

    return _Streams(stream(lcm.channels.object_state), stream(lcm.channels.contact_summary),
                    stream(lcm.channels.iiwa_status), stream(lcm.channels.iiwa_command))  # fmt: skip


def _require(streams: _Streams, lcm, object_name: str | None, scripted: bool) -> str:
    """The object measured (the first in the object state when None); raises TrialLogError for a missing channel
    (the arm's commands are needed only for a scripted rise start)."""
    needed = [(lcm.channels.object_state, streams.objects), (lcm.channels.iiwa_status, streams.status)]
    if scripted:
        needed.append((lcm.channels.iiwa_command, streams.commands))
    for channel, items in needed:
        if not items:
            raise TrialLogError(f"the log has no {channel} messages")
    names = list(streams.objects[0][1].name)
    if not names:
        raise TrialLogError(f"the log's {lcm.channels.object_state} has no objects")
    if object_name is None:
        return names[0]
    if object_name not in names:
        raise TrialLogError(f"no object {object_name!r} in {lcm.channels.object_state} (objects: {names})")
    return object_name


def _joints_at(status: list, times: np.ndarray) -> np.ndarray:
    """The newest measured iiwa joints [rad] at or before each time [s] (the first status before any), (n, 7)."""
    status_times = np.array([t for t, _ in status])
    index = np.maximum(np.searchsorted(status_times, times, side="right") - 1, 0)
    return np.array([status[i][1].joint_position_measured for i in index], dtype=float)


def measure(paths, sim_config, rise_start_s: float | None, object_name: str | None = None, hand_pose=None) -> dict:
    """Verdicts of one trial log (its files `paths`, e.g. lcm-logger's NAME.00, NAME.01) of a run of the
    scene `sim_config` (its robot and channels). rise_start_s [s]: when the rise starts after the arm's
    first command; None: at the palm's lowest sample. hand_pose(q_iiwa) -> X_WH overrides the scene's
    forward kinematics (robot_hand_pose).
    """
    from synteleop.sim import measures

    streams = _streams(paths, sim_config.lcm)
    name = _require(streams, sim_config.lcm, object_name, rise_start_s is not None)
    hand_pose = hand_pose or robot_hand_pose(sim_config)
    times = np.array([t for t, _ in streams.objects])
    p_WO = np.array([msg.position[list(msg.name).index(name)] for _, msg in streams.objects], dtype=float)
    palm = np.array([measures.palm_center_W(hand_pose(q)) for q in _joints_at(streams.status, times)])
    t_rise = times[int(np.argmin(palm[:, 2]))] if rise_start_s is None else streams.commands[0][0] + rise_start_s
    heights = p_WO[:, 2] - p_WO[0, 2]
    distances = np.linalg.norm(p_WO - palm, axis=1)
    t0 = times[0]
    return {
        "object": name,
        "grasped": _grasped_at(streams.contacts, name, t_rise),
        "lifted": measures.lifted(float(heights[-1]), distances[times >= t_rise]),
        "lift_height_m": float(heights[-1]),
        "final_palm_distance_m": float(distances[-1]),
        "rise_start_s": float(t_rise - t0),
        "trace": {"t": (times - t0).tolist(), "height": heights.tolist(), "palm_distance": distances.tolist()},
    }


def _grasped_at(contacts: list, name: str, t_rise: float) -> bool | None:
    """The contact summary's grasp verdict for `name` at the first sample at or after t_rise [s]."""
    after = [msg for t, msg in contacts if t >= t_rise]
    if not after:
        return None
    msg = after[0]
    names = list(msg.object)
    return bool(msg.grasped[names.index(name)]) if name in names else False


def log_files(stem: str | Path) -> list[Path]:
    """lcm-logger -i's files for a log name: STEM.00, STEM.01, ... (or STEM itself), sorted."""
    stem = Path(stem)
    found = sorted(stem.parent.glob(stem.name + ".[0-9][0-9]"))
    return found or ([stem] if stem.exists() else [])


def robot_hand_pose(sim_config):
    """hand_pose(q_iiwa) -> X_WH on the robot-only plant of a scene config (the hand's joints at rest)."""
    from pydrake.math import RigidTransform, RotationMatrix

    from synteleop.sim.arm_plan import ArmIK
    from synteleop.sim.controllers import make_control_plant

    ik = ArmIK(make_control_plant(sim_config))

    def hand_pose(q_iiwa):
        R, p = ik.pose_of(q_iiwa)
        return RigidTransform(RotationMatrix(R), p)

    return hand_pose
