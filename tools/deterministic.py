"""The whole pipeline in simulation time: operator -> HAND_LANDMARKS -> retarget -> ALLEGRO_COMMAND -> sim.

The same code as the processes, message for message (the tracker's and the
retargeting service's message builders, encode/decode included, and the
simulation's receivers), but driven by one clock: the simulation's. Every
message's utime is its sim time [us]; the simulation applies each command at
its utime (queue clock). Nothing depends on the wall clock, so a run is
bit-identical every time, and runs as fast as the machine allows. Every
message can be written to an LCM log, the same format lcm-logger writes.

Timeline of a trial (the published protocol): the arm follows
arm_plan.ScriptedTrajectory; the operator's script starts with the arm, so
the hand closes at `close_at_s` while the arm holds at the grasp.
"""

import dataclasses
import time
from pathlib import Path

import numpy as np
from drake import lcmt_allegro_command

from synteleop.retarget_core import RetargetConfig, RetargetCore, RetargetFiles
from synteleop.sim.arm_plan import ArmIK, ScriptedTrajectory, TrajectoryConfig
from synteleop.synergies import default_basis
from synteleop_lcm import hand_landmarks_t


@dataclasses.dataclass
class TrialConfig:
    """One trial of the pipeline. Times in seconds."""

    operator_script: str = "power_grasp"
    close_at_s: float = 9.0
    operator_fps: float = 30.0
    noise_mm: float = 0.0
    dropout: float = 0.0
    seed: int = 0
    arm_period_s: float = 0.01
    # Delay from a landmarks frame to its command reaching the simulation [s] (0: same tick).
    command_delay_s: float = 0.0
    trajectory: TrajectoryConfig = dataclasses.field(default_factory=TrajectoryConfig)
    retarget: RetargetConfig = dataclasses.field(default_factory=RetargetConfig)
    p_HG: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.0, 0.082])
    # Extra simulated time after the trajectory ends [s].
    tail_s: float = 1.0


class LogWriter:
    """Write (channel, encoded message, utime) events to an LCM log file."""

    def __init__(self, path: str | Path):
        import lcm

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._log = lcm.EventLog(str(path), "w", overwrite=True)

    def write(self, channel: str, data: bytes, utime: int) -> None:
        self._log.write_event(int(utime), channel, data)

    def close(self) -> None:
        self._log.close()


def run_trial(
    sim_config,
    trial: TrialConfig,
    *,
    log_path: str | Path | None = None,
    status_period_s: float = 0.01,
    on_sample=None,
    operator=None,
    meshcat=None,
    server=None,
    log_status: bool = False,
) -> dict:
    """Run one trial; returns a summary (object heights, grasp/lift verdicts, rejected landmarks, timings).

    `operator` (optional) replaces the synthetic script: a callable t -> RenderedFrame, or an object
    with frames(times) -> [RenderedFrame] (SyntheticOperator: all frames rendered in one batch).
    `on_sample(t, server)` is called every status period (for traces); `meshcat` draws the run.
    `server`: a queue-mode simulation of `sim_config` already reset (SimulationServer.reset) to
    reuse instead of building one; the run is the same as with a new build.
    `log_status`: also write the simulation's status channels (IIWA_STATUS, ALLEGRO_STATUS, OBJECT_STATE,
    CONTACT_SUMMARY, as configured) to the log every status period, as lcm-logger records them live.
    """
    from synteleop.sim.server import build_simulation

    wall0 = time.perf_counter()
    if server is None:
        server = build_simulation(sim_config, meshcat=meshcat, command_source="queue")
    obj = list(server.handles.object_bodies)[0]
    p_obj0 = server.object_pose(obj).translation().copy()
    traj_cfg = dataclasses.replace(trial.trajectory, object_xyz=[float(v) for v in p_obj0])
    trajectory, core = _start(server, trial, traj_cfg)
    operator = _scripted_operator(trial) if operator is None else operator
    writer = LogWriter(log_path) if log_path else None
    end = traj_cfg.duration + trial.tail_s
    frames = _Frames(operator, 1.0 / trial.operator_fps, end)
    n_arm = int(np.floor(end / trial.arm_period_s)) + 1
    trace = _Trace(server, obj, p_obj0)
    status = _status_outputs(server) if log_status else []
    summary_port = _summary_port(server) if frames.watcher is not None else None
    next_frame, next_arm = 0, 0
    t_status = 0.0
    grasp_contacts = None
    while t_status <= end + 1e-9:
        if grasp_contacts is None and t_status >= traj_cfg.rise_start:
            grasp_contacts = object_contacts(server, obj)
        batch, next_arm = _arm_commands(server, trial, trajectory, t_status, next_arm, n_arm)
        next_frame = _hand_commands(server, trial, core, frames, writer, t_status, next_frame, batch)
        if writer:
            for channel, msg in batch:
                writer.write(channel, msg.encode(), msg.utime)
        server.advance_to(t_status, batch)
        X_WH = trace.sample(t_status)
        if frames.watcher is not None:
            frames.watcher(page_state(server, obj, X_WH, traj_cfg.phase(t_status), t_status, summary_port))
        if writer and log_status:
            _write_status(writer, status, t_status)
        if on_sample is not None:
            on_sample(t_status, server)
        t_status = round(t_status + status_period_s, 9)
    if writer:
        writer.close()
    return _summary(obj, trace, traj_cfg, grasp_contacts, core, operator, time.perf_counter() - wall0)


# This process's RetargetFiles by the config fields they read from: each map and config file is parsed once
# per worker, not once per trial (~45 ms for the coupled map).
_RETARGET_FILES: dict = {}


def _retarget_files(config):
    key = (config.vector_config_file, config.drake_models)
    if key not in _RETARGET_FILES:
        _RETARGET_FILES[key] = RetargetFiles(config)
    return _RETARGET_FILES[key]


def _start(server, trial: TrialConfig, traj_cfg: TrajectoryConfig):
    """The arm trajectory and the retargeting core of the trial; the robot put where both start (nothing
    jumps at t = 0) and the simulator initialized."""
    from synteleop.allegro_map import AllegroLimits
    from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES
    from synteleop.sim.scene import joint_limits

    plant = server.plant
    trajectory = ScriptedTrajectory(ArmIK(server.control_plant, trial.p_HG), traj_cfg)
    lower, upper = joint_limits(plant, ALLEGRO_JOINT_NAMES)
    core = RetargetCore(trial.retarget, default_basis(), AllegroLimits(lower, upper), _retarget_files(trial.retarget))
    ctx = server.plant_context
    for names, values in ((IIWA_JOINT_NAMES, trajectory(0.0)), (ALLEGRO_JOINT_NAMES, core.open_command)):
        for name, q in zip(names, values, strict=True):
            plant.GetJointByName(name).set_angle(ctx, float(q))
    server.simulator.Initialize()
    return trajectory, core


def _scripted_operator(trial: TrialConfig):
    from synteleop.synthetic_operator import SyntheticOperator, make_script

    return SyntheticOperator(
        make_script(trial.operator_script, close_at_s=trial.close_at_s),
        noise_m=trial.noise_mm / 1000.0,
        dropout=trial.dropout,
        seed=trial.seed,
    )


class _Frames:
    """The operator's frames at multiples of `period` [s] up to `end` [s]: rendered in one batch, or one
    at a time when the operator's script watches the page (`watcher`, its observe method)."""

    def __init__(self, operator, period: float, end: float):
        self.period = period
        self.count = int(np.floor(end / period)) + 1
        self.watcher = getattr(getattr(operator, "script", None), "observe", None)
        batch = hasattr(operator, "frames") and self.watcher is None
        self._rendered = operator.frames([i * period for i in range(self.count)]) if batch else None
        self._render = getattr(operator, "frame", operator)

    def __call__(self, index: int, t: float):
        return self._rendered[index] if self._rendered is not None else self._render(t)


def _arm_commands(server, trial: TrialConfig, trajectory, t_status: float, next_arm: int, n_arm: int):
    """The arm's commands due by t_status [s], as a new batch, and the next command's index."""
    from synteleop.processes.arm import iiwa_command

    batch = []
    while next_arm < n_arm and next_arm * trial.arm_period_s <= t_status + 1e-9:
        t = next_arm * trial.arm_period_s
        batch.append((server.config.lcm.channels.iiwa_command, iiwa_command(int(round(t * 1e6)), trajectory(t))))
        next_arm += 1
    return batch, next_arm


def _hand_commands(server, trial, core, frames: _Frames, writer, t_status: float, next_frame: int, batch) -> int:
    """The landmarks frames due by t_status [s] through the tracker's and the service's message code:
    each frame's ALLEGRO_COMMAND appended to `batch` (its HAND_LANDMARKS to the log); the next frame's index."""
    from synteleop.processes.retarget import command_message, sample_from_message
    from synteleop.processes.tracker import landmarks_message
    from synteleop.synthetic_operator import IMAGE_SIZE

    channels = server.config.lcm.channels
    while next_frame < frames.count and next_frame * frames.period <= t_status + 1e-9:
        t = next_frame * frames.period
        utime = int(round(t * 1e6))
        frame = frames(next_frame, t)
        lm = landmarks_message(
            next_frame, utime, world=frame.world if frame.tracking else None,
            image=frame.image if frame.tracking else None, size=IMAGE_SIZE,
            source=f"synthetic:{trial.operator_script}", utime=utime,
        )  # fmt: skip
        data = lm.encode()
        if writer:
            writer.write(channels.hand_landmarks, data, utime)
        out = core.step(sample_from_message(hand_landmarks_t.decode(data)))
        cmd = command_message(utime + int(round(trial.command_delay_s * 1e6)), out.command)
        batch.append((channels.allegro_command, lcmt_allegro_command.decode(cmd.encode())))
        next_frame += 1
    return next_frame


class _Trace:
    """Per status sample: the object's rise [m] and distance to the palm centre [m], and its top speed [m/s]."""

    def __init__(self, server, obj: str, p_obj0):
        self.server, self.obj, self.p_obj0 = server, obj, p_obj0
        self.times, self.heights, self.palm_distance = [], [], []
        self.max_speed = 0.0

    def sample(self, t: float):
        """Record the state at sim time t [s]; returns X_WH, the hand's pose."""
        from synteleop.robot import HAND_FRAME
        from synteleop.sim import measures

        p = self.server.object_pose(self.obj).translation()
        v = self.server.object_velocity(self.obj).translational()
        self.max_speed = max(self.max_speed, float(np.linalg.norm(v)))
        X_WH = self.server.frame_pose(HAND_FRAME)
        self.times.append(t)
        self.heights.append(float(p[2] - self.p_obj0[2]))
        self.palm_distance.append(float(np.linalg.norm(p - measures.palm_center_W(X_WH))))
        return X_WH


def _summary(obj, trace: _Trace, traj_cfg, grasp_contacts, core, operator, wall: float) -> dict:
    from synteleop.sim import measures

    heights_a, dist_a, times_a = np.array(trace.heights), np.array(trace.palm_distance), np.array(trace.times)
    rising = times_a >= traj_cfg.rise_start
    script = getattr(operator, "script", None)
    return {
        "object": obj,
        "grasped": grasp_contacts is not None and measures.grasped(grasp_contacts),
        "contacts_at_rise": list(grasp_contacts.links) if grasp_contacts is not None else [],
        "lifted": measures.lifted(heights_a[-1], dist_a[rising]),
        "lift_height_m": float(heights_a[-1]),
        "final_palm_distance_m": float(dist_a[-1]),
        "max_object_speed": trace.max_speed,
        "sim_time_s": float(times_a[-1]),
        # Landmarks frames the retargeting step could not use (NaN/inf, degenerate palm): held like lost ones.
        "landmarks_rejected": core.landmarks_rejected,
        "wall_time_s": wall,
        "realtime_factor": float(times_a[-1] / wall) if wall > 0 else None,
        "trace": {"t": times_a.tolist(), "height": heights_a.tolist(), "palm_distance": dist_a.tolist()},
        "operator_events": list(getattr(script, "events", [])),
        "operator_amplitude": getattr(script, "amplitude", None),
        "operator_thumb_amplitude": getattr(script, "thumb_amplitude", None),
    }


def _status_outputs(server) -> list[tuple]:
    """(channel, its diagram output port, the server's context) of each status channel, looked up once."""
    from synteleop.sim.server import status_ports

    return [(channel, server.diagram.GetOutputPort(port), server.context)
            for channel, port in status_ports(server.config.lcm).items()]  # fmt: skip


def _write_status(writer: LogWriter, status: list[tuple], t: float) -> None:
    """The simulation's status messages (_status_outputs) at sim time t [s], stamped with t."""
    utime = int(round(t * 1e6))
    for channel, port, context in status:
        writer.write(channel, port.Eval(context).encode(), utime)


def _summary_port(server):
    """The diagram's CONTACT_SUMMARY output port."""
    from synteleop.sim.server import status_ports

    lc = server.config.lcm
    return server.diagram.GetOutputPort(status_ports(lc)[lc.channels.contact_summary])


def page_state(server, object_name: str, X_WH, arm_phase: str, t: float, summary_port=None):
    """What the operator page shows now (visual_operator.Seen): arm phase, digits touching and their drawn
    normal force [N] (the simulation's CONTACT_SUMMARY message now), the object's position in the hand
    frame [m]. The message is the diagram's cached output, so logging it after this costs nothing more.
    `summary_port`: _summary_port(server), looked up once by a caller that asks every status period."""
    from synteleop.sim.measures import object_in_hand
    from synteleop.visual_operator import Seen

    summary = (summary_port or _summary_port(server)).Eval(server.context)
    i = list(summary.object).index(object_name)
    p_HO = object_in_hand(X_WH, server.object_pose(object_name).translation())
    return Seen(t=t, arm_phase=arm_phase, digits=tuple(summary.digits[i].split()),
                force_n=summary.total_normal_force[i], p_HO=tuple(float(v) for v in p_HO))  # fmt: skip


def object_contacts(server, object_name: str):
    """The hand's contacts with one object of the server's scene now (sim.measures.HandContacts)."""
    from synteleop.sim.measures import hand_contacts

    body = server.handles.object_bodies[object_name]
    return hand_contacts(server.plant, server.plant_context, server.handles.hand, body)
