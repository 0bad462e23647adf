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

from synteleop.retarget_core import RetargetConfig, RetargetCore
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
    from synteleop.allegro_map import AllegroLimits
    from synteleop.processes.arm import iiwa_command
    from synteleop.processes.retarget import command_message, sample_from_message
    from synteleop.processes.tracker import landmarks_message
    from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES
    from synteleop.sim import measures
    from synteleop.sim.scene import joint_limits
    from synteleop.sim.server import build_simulation
    from synteleop.synthetic_operator import IMAGE_SIZE, SyntheticOperator, make_script

    wall0 = time.perf_counter()
    if server is None:
        server = build_simulation(sim_config, meshcat=meshcat, command_source="queue")
    plant, channels = server.plant, server.config.lcm.channels
    names = list(server.handles.object_bodies)
    obj = names[0]
    p_obj0 = server.object_pose(obj).translation().copy()

    ik = ArmIK(server.control_plant, trial.p_HG)
    traj_cfg = dataclasses.replace(trial.trajectory, object_xyz=[float(v) for v in p_obj0])
    trajectory = ScriptedTrajectory(ik, traj_cfg)
    lower, upper = joint_limits(plant, ALLEGRO_JOINT_NAMES)
    core = RetargetCore(trial.retarget, default_basis(), AllegroLimits(lower, upper))

    # Start the robot where the scripts start, so nothing jumps at t = 0.
    ctx = server.plant_context
    for names, values in ((IIWA_JOINT_NAMES, trajectory(0.0)), (ALLEGRO_JOINT_NAMES, core.open_command)):
        for name, q in zip(names, values, strict=True):
            plant.GetJointByName(name).set_angle(ctx, float(q))
    server.simulator.Initialize()

    if operator is None:
        operator = SyntheticOperator(
            make_script(trial.operator_script, close_at_s=trial.close_at_s),
            noise_m=trial.noise_mm / 1000.0,
            dropout=trial.dropout,
            seed=trial.seed,
        )
    writer = LogWriter(log_path) if log_path else None
    end = traj_cfg.duration + trial.tail_s
    frame_period = 1.0 / trial.operator_fps
    n_frames = int(np.floor(end / frame_period)) + 1
    # A closed-loop operator's script watches the page (observe), so its frames are rendered one at a time.
    watcher = getattr(getattr(operator, "script", None), "observe", None)
    batch_frames = hasattr(operator, "frames") and watcher is None
    rendered = operator.frames([i * frame_period for i in range(n_frames)]) if batch_frames else None
    render = getattr(operator, "frame", operator)
    n_arm = int(np.floor(end / trial.arm_period_s)) + 1

    heights, palm_distance, times = [], [], []
    max_speed = 0.0
    next_frame, next_arm = 0, 0
    t_status = 0.0
    grasp_contacts = None
    while t_status <= end + 1e-9:
        if grasp_contacts is None and t_status >= traj_cfg.rise_start:
            grasp_contacts = object_contacts(server, obj)
        batch = []
        while next_arm < n_arm and next_arm * trial.arm_period_s <= t_status + 1e-9:
            t = next_arm * trial.arm_period_s
            batch.append((channels.iiwa_command, iiwa_command(int(round(t * 1e6)), trajectory(t))))
            next_arm += 1
        while next_frame < n_frames and next_frame * frame_period <= t_status + 1e-9:
            t = next_frame * frame_period
            utime = int(round(t * 1e6))
            frame = rendered[next_frame] if rendered is not None else render(t)
            lm = landmarks_message(
                next_frame, utime, world=frame.world if frame.tracking else None,
                image=frame.image if frame.tracking else None, size=IMAGE_SIZE,
                source=f"synthetic:{trial.operator_script}", utime=utime,
            )  # fmt: skip
            data = lm.encode()
            if writer:
                writer.write(channels.hand_landmarks, data, utime)
            sample = sample_from_message(hand_landmarks_t.decode(data))
            out = core.step(sample)
            cmd = command_message(utime + int(round(trial.command_delay_s * 1e6)), out.command)
            batch.append((channels.allegro_command, lcmt_allegro_command.decode(cmd.encode())))
            next_frame += 1
        if writer:
            for channel, msg in batch:
                writer.write(channel, msg.encode(), msg.utime)
        server.advance_to(t_status, batch)
        p = server.object_pose(obj).translation()
        v = server.object_velocity(obj).translational()
        max_speed = max(max_speed, float(np.linalg.norm(v)))
        X_WH = server.frame_pose("hand_root")
        palm = measures.palm_center_W(X_WH)
        if watcher is not None:
            watcher(page_state(server, obj, X_WH, traj_cfg.phase(t_status), t_status))
        times.append(t_status)
        heights.append(float(p[2] - p_obj0[2]))
        palm_distance.append(float(np.linalg.norm(p - palm)))
        if writer and log_status:
            _write_status(writer, server, t_status)
        if on_sample is not None:
            on_sample(t_status, server)
        t_status = round(t_status + status_period_s, 9)
    if writer:
        writer.close()

    heights_a, dist_a, times_a = np.array(heights), np.array(palm_distance), np.array(times)
    rising = times_a >= traj_cfg.rise_start
    wall = time.perf_counter() - wall0
    return {
        "object": obj,
        "grasped": grasp_contacts is not None and measures.grasped(grasp_contacts),
        "contacts_at_rise": list(grasp_contacts.links) if grasp_contacts is not None else [],
        "lifted": measures.lifted(heights_a[-1], dist_a[rising]),
        "lift_height_m": float(heights_a[-1]),
        "final_palm_distance_m": float(dist_a[-1]),
        "max_object_speed": max_speed,
        "sim_time_s": float(times_a[-1]),
        # Landmarks frames the retargeting step could not use (NaN/inf, degenerate palm): held like lost ones.
        "landmarks_rejected": core.landmarks_rejected,
        "wall_time_s": wall,
        "realtime_factor": float(times_a[-1] / wall) if wall > 0 else None,
        "trace": {"t": times_a.tolist(), "height": heights_a.tolist(), "palm_distance": dist_a.tolist()},
        "operator_events": list(getattr(getattr(operator, "script", None), "events", [])),
        "operator_amplitude": getattr(getattr(operator, "script", None), "amplitude", None),
        "operator_thumb_amplitude": getattr(getattr(operator, "script", None), "thumb_amplitude", None),
    }


def _write_status(writer: LogWriter, server, t: float) -> None:
    """The simulation's status messages at sim time t [s], stamped with t."""
    from synteleop.sim.server import status_ports

    utime = int(round(t * 1e6))
    for channel, port in status_ports(server.config.lcm).items():
        writer.write(channel, server.diagram.GetOutputPort(port).Eval(server.context).encode(), utime)


def page_state(server, object_name: str, X_WH, arm_phase: str, t: float):
    """What the operator page shows now (visual_operator.Seen): arm phase, digits touching, their drawn
    normal force [N], the object's position in the hand frame [m]."""
    from synteleop.sim.measures import object_in_hand
    from synteleop.visual_operator import Seen

    contacts = object_contacts(server, object_name)
    p_HO = object_in_hand(X_WH, server.object_pose(object_name).translation())
    return Seen(t=t, arm_phase=arm_phase, digits=contacts.digits, force_n=contacts.total_normal_force,
                p_HO=tuple(float(v) for v in p_HO))  # fmt: skip


def object_contacts(server, object_name: str):
    """The hand's contacts with one object of the server's scene now (sim.measures.HandContacts)."""
    from synteleop.sim.measures import hand_contacts

    body = server.handles.object_bodies[object_name]
    return hand_contacts(server.plant, server.plant_context, server.handles.hand, body)
