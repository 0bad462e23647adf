"""Arm pose commander: Meshcat sliders, the scripted trajectory or the operator's wrist -> IK -> IIWA_COMMAND.

Channels out: IIWA_COMMAND (drake lcmt_iiwa_command, iiwa_joint_1..7 [rad]),
TELEOP_MODE (the page's mode buttons), SYNTELEOP_STATUS (heartbeat). Channels
in: IIWA_STATUS, ALLEGRO_STATUS, OBJECT_STATE (to draw the live robot and
objects on the operator's page); HAND_LANDMARKS, SYNERGY_STATE,
TELEOP_MODE_APPLIED, CONTACT_SUMMARY, SYNTELEOP_STATUS (the page's status rows);
with --source wrist also HAND_POSE (the wrist's pose) and HAND_LANDMARKS (the clutch gesture).

    synteleop arm                     # sliders for the grasp frame's pose on the operator's page
    synteleop arm --scripted          # the published trajectory, then exit 0
    synteleop arm --scripted --approach side   # ... with the palm beside the object (top|side|auto)
    synteleop arm --source wrist      # the end effector follows the hand's pose (clutch: button or gesture)

`--source sliders|script|wrist` (`--scripted` is `--source script`; sliders are the default). The
wrist source waits for IIWA_STATUS (the start posture), then runs synteleop.sim.wrist_follow at
100 Hz of HAND_POSE message time and publishes the newest joint target every `period` of wall time;
its page has a Clutch button (key K) and rows for the clutch, the tracking and the IK.

The operator's page (Drake Meshcat, URL printed at start, bound to localhost;
processes/page_server.py serves it with the controls panel open) shows the
robot and objects as the simulation reports them from `camera_position`
looking at `camera_target`, the sliders (x, y, z [m] and roll, pitch, yaw
[rad] of the grasp frame G in W), the IK target (a sphere: green when solved,
red when IK failed; the last solution is then held, and the "IK status" row
says so), the mode buttons (k, projection, retargeter, map, pause; each with
a key) and the status rows (tracking, applied mode, real-time factor,
latency, contacts): processes/operator_panel.py. The scripted mode's page has
the status rows but no mode buttons (the experiment sets the mode).

The scripted approach is `trajectory.approach` (or --approach): top, side or
auto (synteleop.sim.arm_plan). Side and auto need the object's visible bounding
box: unless `trajectory.object_size` is set, it is measured on the scene
config's object of the name OBJECT_STATE reports (its first object with
--aim-at-config).
"""

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np
from drake import lcmt_allegro_status, lcmt_iiwa_command, lcmt_iiwa_status

from synteleop.config import load_config
from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES
from synteleop.sim.arm_plan import (
    DEFAULT_SEED,
    R_WH_PALM_DOWN,
    ArmIK,
    ArmIKError,
    ScriptedTrajectory,
    TrajectoryConfig,
)
from synteleop.sim.wrist_follow import SOLVED
from synteleop.wrist_teleop import WristConfig
from synteleop_lcm import hand_landmarks_t, hand_pose_t, object_state_t

from .operator_panel import ModeButtons, StatusPanel, StatusSources, status_rows
from .page_server import PageServer
from .runtime import (
    ProcessRuntime,
    SimClock,
    add_common_arguments,
    channels_of,
    latency_stats,
    now_utime,
    setup_logging,
)

log = logging.getLogger("synteleop.arm")
SOURCES = ("sliders", "script", "wrist")
CLUTCH_BUTTON = ("Clutch [K]", "KeyK")
LATENCY_SAMPLES = 100_000  # at most this many latency samples are kept (an hour at 30 frames a second)


@dataclasses.dataclass
class ArmConfig:
    """Arm commander settings."""

    # Simulation scene YAML whose robot (mount transform) and objects are drawn; "" = sim/scene.yaml.
    sim_config: str = ""
    # Grasp frame G in the hand frame H [m]: where the object centre sits at the grasp.
    p_HG: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.0, 0.082])
    # Command period [s].
    period: float = 0.01
    # Refresh period of the operator's page [s].
    draw_period: float = 0.05
    trajectory: TrajectoryConfig = dataclasses.field(default_factory=TrajectoryConfig)
    # Meshcat port of the operator's page (0 = any free port).
    meshcat_port: int = 0
    # Port of the page with its controls panel open (processes/page_server.py; 0 = any free port).
    page_port: int = 0
    # Where the page's camera starts, and the point it looks at, in W [m]: the table and the hand.
    camera_position: list[float] = dataclasses.field(default_factory=lambda: [1.2, -0.72, 0.72])
    camera_target: list[float] = dataclasses.field(default_factory=lambda: [0.5, 0.0, 0.25])
    # Shortest time between two rewrites of the status rows [s].
    status_period: float = 0.25
    # The wrist source (--source wrist): clutch, scaling, workspace box, rate limits, orientation.
    wrist: WristConfig = dataclasses.field(default_factory=WristConfig)
    # Wrist source: diff IK rows, "pose" (6, orientation held or followed) or "position" (3, orientation free).
    wrist_ik_rows: str = "pose"

    def validate(self) -> None:
        """Raise ValueError for a bad trajectory (approach, bounding box), wrist mapping or page camera."""
        self.trajectory.validate()
        self.wrist.validate()
        if self.wrist_ik_rows not in ("pose", "position"):
            raise ValueError(f"wrist_ik_rows must be 'pose' or 'position', not {self.wrist_ik_rows!r}")
        camera, target = np.asarray(self.camera_position, float), np.asarray(self.camera_target, float)
        if camera.shape != (3,) or target.shape != (3,) or not np.isfinite([*camera, *target]).all():
            raise ValueError("camera_position and camera_target must be 3 finite numbers each [m]")
        if np.allclose(camera, target):
            raise ValueError("camera_position and camera_target must differ")


def iiwa_command(utime: int, q: np.ndarray) -> lcmt_iiwa_command:
    msg = lcmt_iiwa_command()
    msg.utime = int(utime)
    msg.num_joints = len(IIWA_JOINT_NAMES)
    msg.joint_position = [float(v) for v in q]
    msg.num_torques = 0
    msg.joint_torque = []
    return msg


class OperatorPage:
    """Meshcat page: live robot/objects from the status channels, sliders, IK target."""

    SLIDERS = (("x", -0.2, 0.9, 0.005), ("y", -0.7, 0.7, 0.005), ("z", 0.0, 1.0, 0.005),
               ("roll", -np.pi, np.pi, 0.01), ("pitch", -np.pi, np.pi, 0.01), ("yaw", -np.pi, np.pi, 0.01))  # fmt: skip

    def __init__(self, sim_config, *, config: ArmConfig | None = None, sliders: bool = True, initial_pose=None):
        from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams
        from pydrake.systems.framework import DiagramBuilder

        from synteleop.sim.scene import add_scene

        config = config or ArmConfig()
        params = MeshcatParams()
        params.host = "localhost"
        params.port = config.meshcat_port or None
        params.show_stats_plot = False  # its "rtr%" would be this page's, not the simulation's (a status row)
        self.meshcat = Meshcat(params)
        self.meshcat.SetCameraPose(np.asarray(config.camera_position, float), np.asarray(config.camera_target, float))
        self.server = PageServer(self.meshcat, config.page_port)
        self.url = self.server.url
        builder = DiagramBuilder()
        # The simulation's own scene, used only to draw: its state is set from the status channels.
        handles = add_scene(builder, sim_config)
        MeshcatVisualizer.AddToBuilder(builder, handles.scene_graph, self.meshcat, MeshcatVisualizerParams())
        self.plant = handles.plant
        self.object_bodies = handles.object_bodies
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self.ik_ok: bool | None = None
        self.mode_buttons = None
        if sliders:
            pose = initial_pose if initial_pose is not None else np.zeros(6)
            for (name, lo, hi, step), value in zip(self.SLIDERS, pose, strict=True):
                self.meshcat.AddSlider(name, lo, hi, step, float(value))
            self.mode_buttons = ModeButtons(self.meshcat)
            self.ik_ok = True
        self.status = StatusPanel(self.meshcat, config.status_period)
        self.diagram.ForcedPublish(self.context)

    def slider_pose(self) -> np.ndarray:
        return np.array([self.meshcat.GetSliderValue(name) for name, *_ in self.SLIDERS])

    def set_ik_status(self, ok: bool) -> None:
        """The IK row's state (shown with the status rows; a change is shown at once)."""
        changed, self.ik_ok = ok != self.ik_ok, ok
        if changed and self.status.shown:
            self.show_status(self.status.shown[:-1], force=True)

    def show_status(self, rows: list[str], force: bool = False) -> None:
        """The status rows, with the IK row last in slider mode."""
        if self.ik_ok is not None:
            rows = [*rows, "IK status: solved" if self.ik_ok else "IK status: FAILED - holding last solution"]
        self.status.show(rows, time.monotonic(), force=force)

    def close(self) -> None:
        self.server.close()

    def draw_target(self, p_WG: np.ndarray, ok: bool) -> None:
        from pydrake.geometry import Rgba, Sphere
        from pydrake.math import RigidTransform

        self.meshcat.SetObject("ik_target", Sphere(0.015), Rgba(0.1, 0.8, 0.2, 0.8) if ok else Rgba(0.9, 0.1, 0.1, 0.8))
        self.meshcat.SetTransform("ik_target", RigidTransform(np.asarray(p_WG, dtype=float)))

    def draw(self, iiwa_q, hand_q, objects) -> None:
        """Pose the robot (arm and hand joint positions by name) and objects, and publish."""
        plant, ctx = self.plant, self.plant_context
        for names, values in ((IIWA_JOINT_NAMES, iiwa_q), (ALLEGRO_JOINT_NAMES, hand_q)):
            if values is not None and len(values) == len(names):
                for name, value in zip(names, values, strict=True):
                    plant.GetJointByName(name).set_angle(ctx, float(value))
        from pydrake.common.eigen_geometry import Quaternion
        from pydrake.math import RigidTransform

        for name, (position, quaternion) in (objects or {}).items():
            body = self.object_bodies.get(name)
            q = np.asarray(quaternion, dtype=float)
            p = np.asarray(position, dtype=float)
            if (
                body is None
                or q.shape != (4,)
                or p.shape != (3,)
                or not (np.isfinite(q).all() and np.isfinite(p).all())
            ):
                continue
            scale = np.abs(q).max()
            if scale == 0.0:
                continue
            q = q / scale  # no overflow in the norm, however large the entries
            plant.SetFreeBodyPose(ctx, body, RigidTransform(Quaternion(q / np.linalg.norm(q)), p))
        self.diagram.ForcedPublish(self.context)


class LiveState:
    """Latest robot and object state from the status channels (bad messages counted, ignored)."""

    def __init__(self, rt: ProcessRuntime):
        self.rt = rt
        self.iiwa_q = None
        self.hand_q = None
        self.objects: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        rt.lcm.subscribe(rt.channels.iiwa_status, self._on_iiwa)
        rt.lcm.subscribe(rt.channels.allegro_status, self._on_allegro)
        rt.lcm.subscribe(rt.channels.object_state, self._on_objects)

    def _on_iiwa(self, channel, data):
        msg = self.rt.decode(lcmt_iiwa_status, data, channel)
        if msg is not None:
            self.iiwa_q = self._joints(channel, msg, 7, self.iiwa_q)

    def _on_allegro(self, channel, data):
        msg = self.rt.decode(lcmt_allegro_status, data, channel)
        if msg is not None:
            self.hand_q = self._joints(channel, msg, 16, self.hand_q)

    def _joints(self, channel, msg, n: int, previous):
        q = np.asarray(msg.joint_position_measured, dtype=float)
        if msg.num_joints != n or q.shape != (n,) or not np.isfinite(q).all():
            self.rt.count(
                f"{channel}_rejected_invalid", warn=f"{channel} with {msg.num_joints} joints or non-finite values"
            )
            return previous
        return q

    def _on_objects(self, channel, data):
        msg = self.rt.decode(object_state_t, data, channel)
        if msg is None:
            return
        objects = {}
        for name, p, q in zip(msg.name, msg.position, msg.quaternion, strict=False):
            p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
            if (
                p.shape == (3,)
                and q.shape == (4,)
                and np.isfinite(p).all()
                and np.isfinite(q).all()
                and np.abs(q).max() > 0
            ):
                objects[name] = (p, q)
            else:
                self.rt.count(f"{channel}_rejected_invalid", warn=f"{channel}: unusable pose of {name!r}")
        self.objects = objects or self.objects


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--source", choices=SOURCES, help="what drives the arm: sliders (default), script (= --scripted), wrist"
    )
    parser.add_argument("--scripted", action="store_true", help="run the published trajectory once, then exit")
    parser.add_argument("--headless", action="store_true", help="no Meshcat page (scripted and wrist modes)")
    parser.add_argument("--sim-config", help="scene YAML (overrides the config's sim_config)")
    parser.add_argument(
        "--aim-at-config", action="store_true", help="scripted: aim at trajectory.object_xyz, not the reported object"
    )
    parser.add_argument(
        "--wait-timeout",
        type=float,
        default=120.0,
        help="scripted: wait this long for the object's state (and, with --clock sim, for the simulation's clock to "
        "move); wrist: for the arm's status [s]",
    )
    parser.add_argument("--prompt", help="a line of instructions for the operator, shown on the page and printed")
    parser.add_argument(
        "--approach", choices=["top", "side", "auto"], help="scripted: the arm's approach (overrides the config's)"
    )
    parser.add_argument(
        "--clock",
        choices=("wall", "sim"),
        default="wall",
        help="scripted: follow the trajectory by the wall clock, or by the simulation's (the utime of the iiwa's "
        "status messages), so the arm keeps step with the simulated robot on a loaded host",
    )
    parser.add_argument("--summary", help="wrist: write counters and latencies (JSON) here at exit")
    add_common_arguments(parser)


def run(args: argparse.Namespace) -> int:
    import os

    from synteleop.sim.config import load_sim_config
    from synteleop.sim.controllers import make_control_plant

    setup_logging(args.log_level)
    config = load_config(ArmConfig, args.config)
    sim_config = load_sim_config(args.sim_config or config.sim_config or None)
    headless = args.headless or os.environ.get("SYNTELEOP_HEADLESS") == "1"
    ik = ArmIK(make_control_plant(sim_config), config.p_HG)
    rt = ProcessRuntime("arm", args.lcm_url, channels=channels_of(args), duration=args.duration)
    live = LiveState(rt)
    source = source_of(args)
    if source == "wrist":
        return _run_wrist(rt, config, sim_config, live, args, headless)
    if source == "script":
        if args.approach:
            config.trajectory.approach = args.approach
        name = None
        if not args.aim_at_config:
            # Aim where the simulation says the object is (this also waits for the simulation).
            found = _wait_for_object(rt, live, args.wait_timeout)
            if found is None:
                return 0 if not rt.running else _no_object(rt, args.wait_timeout)
            name, xyz = found
            config.trajectory.object_xyz = [float(v) for v in xyz]
        try:
            trajectory = ScriptedTrajectory(ik, with_scene_object_box(config.trajectory, sim_config, name))
        except (ArmIKError, ValueError) as exc:
            log.error("arm: no scripted trajectory: %s", exc)
            return 1
        page = None if headless else OperatorPage(sim_config, config=config, sliders=False)
        if page is not None:
            _print_url(page)
            if args.prompt:
                page.meshcat.AddButton(args.prompt)
        if args.prompt:
            print(f"arm: {args.prompt}", flush=True)
        panel = None if page is None else StatusSources(rt)
        try:
            clock = SimClock(rt, stall_s=args.wait_timeout) if args.clock == "sim" else None
            return _run_scripted(rt, trajectory, config, live, page, panel, clock)
        finally:
            if page is not None:
                page.close()
    if headless:
        raise SystemExit("arm: the slider mode needs the Meshcat page; use --scripted for a headless run")
    q = np.array(DEFAULT_SEED)
    R, p = ik.pose_of(q)
    from pydrake.math import RollPitchYaw, RotationMatrix

    rpy = RollPitchYaw(RotationMatrix(R_WH_PALM_DOWN)).vector()
    page = OperatorPage(sim_config, config=config, sliders=True, initial_pose=np.concatenate([p, rpy]))
    _print_url(page)
    panel = StatusSources(rt)
    try:
        return _run_sliders(rt, ik, q, config, live, page, panel)
    finally:
        page.close()


def source_of(args: argparse.Namespace) -> str:
    """The arm's source from --source and --scripted (which is --source script); SystemExit if they disagree."""
    if args.scripted and args.source not in (None, "script"):
        raise SystemExit(f"arm: --scripted contradicts --source {args.source}")
    return "script" if args.scripted else args.source or "sliders"


def _print_url(page: OperatorPage) -> None:
    print(f"arm: operator page at {page.url}", flush=True)
    if page.server.patched:
        print(f"arm: (Drake's own Meshcat page, controls collapsed: {page.meshcat.web_url()})", flush=True)


def _draw(rt: ProcessRuntime, page: OperatorPage, live: LiveState, panel: StatusSources | None = None) -> None:
    """Redraw the page, its status rows and (slider mode) send its mode requests; a state that cannot be drawn
    is counted and skipped, never fatal."""
    try:
        page.draw(live.iiwa_q, live.hand_q, live.objects)
        if panel is not None:
            page.show_status(status_rows(panel, time.monotonic()))
    except Exception as exc:  # noqa: BLE001 - the page must not take the arm down
        rt.count("draw_errors", warn=f"cannot draw the live state: {exc}")
    if page.mode_buttons is not None:
        for request in page.mode_buttons.poll(now_utime()):
            rt.lcm.publish(rt.channels.teleop_mode, request.encode())
            rt.count("mode_requests")


def with_scene_object_box(trajectory: TrajectoryConfig, sim_config, name: str | None) -> TrajectoryConfig:
    """The trajectory with the visible bounding box of the scene's object `name` (None: the first),
    when its approach needs one and it has none; raises SystemExit if the scene lacks the object."""
    if trajectory.approach == "top" or trajectory.object_size:
        return trajectory
    from synteleop.sim.scene import visible_box

    objects = {o.name: o for o in sim_config.objects}
    obj = objects.get(name) if name is not None else next(iter(objects.values()), None)
    if obj is None:
        missing = f"no object {name!r}" if name is not None else "no objects"
        raise SystemExit(
            f"arm: approach {trajectory.approach!r} needs the object's size, but the scene config has {missing} "
            f"(objects: {sorted(objects)}); set trajectory.object_size"
        )
    return trajectory.with_object_box(*visible_box(obj, sim_config.drake_models))


def _wait_for_object(rt: ProcessRuntime, live: LiveState, timeout_s: float):
    """(name, centre [m]) of the first object in OBJECT_STATE, or None after timeout_s (or a stop request)."""
    rt.state = f"waiting for {rt.channels.object_state}"
    deadline = time.monotonic() + timeout_s
    while rt.running and time.monotonic() < deadline:
        rt.drain(0.1)
        rt.heartbeat()
        if live.objects:
            name, (position, _) = next(iter(live.objects.items()))
            log.info("arm: aiming at %s at %s", name, np.round(position, 3).tolist())
            return name, position
    return None


def _no_object(rt: ProcessRuntime, timeout_s: float) -> int:
    log.error("arm: no %s within %.0f s; is the simulation running?", rt.channels.object_state, timeout_s)
    return 1


def _run_scripted(
    rt, trajectory: ScriptedTrajectory, config: ArmConfig, live: LiveState, page, panel=None, clock=None
) -> int:
    """Publish the trajectory every config.period seconds of the wall clock, or of the simulation's clock
    (a SimClock); 1 if that clock failed (stood still, went back)."""
    rt.state = "scripted"
    start = time.monotonic()
    sim_start = clock.wait_for(None) if clock is not None else None
    if clock is not None and sim_start is None:
        return _clock_failed(clock)
    next_draw = 0.0
    step = 0
    while rt.running:
        t = step * config.period
        if t > trajectory.config.duration:
            break
        if clock is not None and clock.wait_for(sim_start + t) is None:
            return _clock_failed(clock)
        rt.lcm.publish(rt.channels.iiwa_command, iiwa_command(now_utime(), trajectory(t)).encode())
        rt.count("commands")
        rt.heartbeat()
        if page is not None and t >= next_draw:
            _draw(rt, page, live, panel)
            next_draw = t + config.draw_period
        step += 1
        if clock is None:
            rt.spin_until(start + step * config.period)
    rt.state = "done"
    rt.heartbeat(force=True)
    log.info("arm: scripted trajectory done (%d commands)", rt.counters["commands"])
    return 0


def _clock_failed(clock: SimClock) -> int:
    """0 when the wait ended on a stop request, else 1 with the clock's failure logged."""
    if not clock.failure:
        return 0
    log.error("arm: %s; stopping the scripted trajectory", clock.failure)
    return 1


def _run_sliders(rt, ik: ArmIK, q: np.ndarray, config: ArmConfig, live: LiveState, page: OperatorPage, panel) -> int:
    from pydrake.math import RollPitchYaw

    rt.state = "sliders"
    last_pose = None
    next_draw = 0.0
    while rt.running:
        pose = page.slider_pose()
        if last_pose is None or not np.array_equal(pose, last_pose):
            R = RollPitchYaw(pose[3:]).ToRotationMatrix().matrix()
            try:
                q = ik.solve(R, pose[:3], q)
                page.set_ik_status(True)
                page.draw_target(pose[:3], True)
                rt.state = "sliders"
            except ArmIKError as exc:
                rt.count("ik_failures", warn=str(exc))
                page.set_ik_status(False)
                page.draw_target(pose[:3], False)
                rt.state = "ik failed"
            last_pose = pose
        rt.lcm.publish(rt.channels.iiwa_command, iiwa_command(now_utime(), q).encode())
        rt.count("commands")
        rt.heartbeat()
        now = time.monotonic()
        if now >= next_draw:
            _draw(rt, page, live, panel)
            next_draw = now + config.draw_period
        rt.spin_until(now + config.period)
    return 0


class WristInput:
    """HAND_POSE and HAND_LANDMARKS -> the follower (bad messages counted, ignored). A pose the follower takes is
    answered at once by `publish` (the joint target it gives), and its latency is kept: frame capture and pose
    publish -> that command's publish [ms]."""

    def __init__(self, rt: ProcessRuntime, follower, publish):
        self.rt, self.follower, self.publish = rt, follower, publish
        self.from_capture: list[float] = []
        self.from_pose: list[float] = []
        rt.lcm.subscribe(rt.channels.hand_pose, self._on_pose)
        rt.lcm.subscribe(rt.channels.hand_landmarks, self._on_landmarks)

    def _on_pose(self, channel, data):
        msg = self.rt.decode(hand_pose_t, data, channel)
        if msg is None:
            return
        handle_hand_pose(self.follower, msg)
        latest = self.follower.mapper.pose
        if latest is not None and latest.utime == msg.utime:
            self.publish()
            self._keep_latency(now_utime(), msg)

    def _keep_latency(self, now: int, msg: hand_pose_t) -> None:
        if len(self.from_pose) >= LATENCY_SAMPLES:
            return
        self.from_pose.append((now - msg.utime) / 1e3)
        if 0 < msg.capture_utime <= msg.utime:
            self.from_capture.append((now - msg.capture_utime) / 1e3)

    def summary(self) -> dict:
        """{"from_capture": stats, "from_pose": stats} [ms] (processes.runtime.latency_stats)."""
        return {"from_capture": latency_stats(self.from_capture), "from_pose": latency_stats(self.from_pose)}

    def _on_landmarks(self, channel, data):
        msg = self.rt.decode(hand_landmarks_t, data, channel)
        if msg is not None:
            handle_landmarks(self.follower, msg)


def handle_hand_pose(follower, msg: hand_pose_t) -> None:
    """One decoded HAND_POSE into the follower (the one path of the process and of replays)."""
    p, R = np.asarray(msg.p_CH, float), np.asarray(msg.R_CH, float)
    valid = bool(msg.valid) and p.shape == (3,) and R.shape == (3, 3)
    follower.on_hand_pose(msg.utime, valid, p, R, capture_utime=msg.capture_utime)


def handle_landmarks(follower, msg: hand_landmarks_t) -> None:
    """One decoded HAND_LANDMARKS into the follower's clutch gesture."""
    tracking = msg.tracking_state == hand_landmarks_t.TRACKING
    follower.on_landmarks(msg.utime, np.asarray(msg.world_landmarks, float) if tracking else None)


def make_follower(config: ArmConfig, sim_config, q0: np.ndarray):
    """The wrist follower of this config from arm joints q0 [rad]."""
    from synteleop.sim.controllers import make_control_plant
    from synteleop.sim.wrist_follow import WristDiffIK, WristFollower

    ik = WristDiffIK(make_control_plant(sim_config), config.p_HG, config.period, rows=config.wrist_ik_rows)
    return WristFollower(config.wrist, ik, q0)


def wrist_rows(follower) -> list[str]:
    """The wrist source's status rows: clutch, tracking, IK."""
    m, c = follower.mapper, follower.counters
    clutch = "ENGAGED" if m.engaged else "free"
    ik = follower.ik_status if c.ik_failures == 0 else f"{follower.ik_status} ({c.ik_failures} failures)"
    return [
        f"clutch: {clutch} (button K or thumb-little touch)",
        f"wrist: {m.status}, {c.poses} poses ({c.invalid} invalid, {c.stale} stale)",
        f"wrist IK: {ik}",
    ]


def _wait_for_posture(rt: ProcessRuntime, live: LiveState, timeout_s: float):
    """The arm's measured joints from IIWA_STATUS [rad], or None after timeout_s (or a stop request)."""
    rt.state = f"waiting for {rt.channels.iiwa_status}"
    deadline = time.monotonic() + timeout_s
    while rt.running and time.monotonic() < deadline and live.iiwa_q is None:
        rt.drain(0.1)
        rt.heartbeat()
    return None if live.iiwa_q is None else live.iiwa_q.copy()


def _run_wrist(rt, config: ArmConfig, sim_config, live: LiveState, args, headless: bool) -> int:
    q0 = _wait_for_posture(rt, live, args.wait_timeout)
    if q0 is None:
        if not rt.running:
            return 0
        log.error("arm: no %s within %.0f s; is the simulation running?", rt.channels.iiwa_status, args.wait_timeout)
        return 1
    follower = make_follower(config, sim_config, q0)
    wrist_input = WristInput(rt, follower, lambda: publish_target(rt, follower))
    page = None if headless else OperatorPage(sim_config, config=config, sliders=False)
    panel = None
    if page is not None:
        page.meshcat.AddButton(*CLUTCH_BUTTON)
        _print_url(page)
        panel = StatusSources(rt)
    print(f"arm: following the wrist from q = {np.round(q0, 3).tolist()}", flush=True)
    try:
        return _loop_wrist(rt, config, follower, live, page, panel)
    finally:
        if page is not None:
            page.close()
        if args.summary:
            write_summary(args.summary, rt, wrist_input)


def publish_target(rt: ProcessRuntime, follower) -> None:
    """The follower's joint target on IIWA_COMMAND, stamped now."""
    rt.lcm.publish(rt.channels.iiwa_command, iiwa_command(now_utime(), follower.q).encode())
    rt.count("commands")


def write_summary(path: str, rt: ProcessRuntime, wrist_input: WristInput) -> None:
    """The wrist run's counters and latencies [ms] as JSON."""
    summary = {"counters": dict(rt.counters), "wrist_latency_ms": wrist_input.summary()}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(summary, indent=1) + "\n")


def _loop_wrist(rt, config: ArmConfig, follower, live: LiveState, page, panel) -> int:
    clicks, next_draw = 0, 0.0
    while rt.running:
        if page is not None:
            clicks = _poll_clutch(page, follower, clicks)
        publish_target(rt, follower)
        _wrist_counters(rt, follower)
        rt.heartbeat()
        now = time.monotonic()
        if page is not None and now >= next_draw:
            _draw(rt, page, live, None)
            page.draw_target(follower.mapper.p_WE, follower.ik_status == SOLVED)
            page.show_status([*(status_rows(panel, now) if panel else []), *wrist_rows(follower)])
            next_draw = now + config.draw_period
        rt.spin_until(now + config.period)
    _wrist_counters(rt, follower)
    rt.heartbeat(force=True)
    return 0


def _poll_clutch(page: OperatorPage, follower, clicks: int) -> int:
    """Toggle the clutch once per click of the page's Clutch button since the last poll; the click count."""
    now = page.meshcat.GetButtonClicks(CLUTCH_BUTTON[0])
    for _ in range(max(0, now - clicks)):
        follower.mapper.toggle()
    return now


def _wrist_counters(rt: ProcessRuntime, follower) -> None:
    c, m = follower.counters, follower.mapper
    rt.state = f"wrist {'engaged' if m.engaged else 'free'}: {m.status}"
    for key, value in (("wrist_poses", c.poses), ("wrist_invalid", c.invalid), ("wrist_stale", c.stale),
                       ("wrist_ticks", c.ticks), ("wrist_holds", c.holds), ("ik_failures", c.ik_failures),
                       ("ik_stuck", c.ik_stuck), ("ik_no_solution", c.ik_no_solution),
                       ("clutch_toggles", m.toggles), ("gesture_toggles", c.gesture_toggles),
                       ("wrist_resyncs", c.resyncs)):  # fmt: skip
        rt.counters[key] = value
