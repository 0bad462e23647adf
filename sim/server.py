"""The simulation as one Drake diagram, with its LCM interface and two clocks.

Diagram (names as in the code):
  plant (+ scene_graph)  state -> robot_state (46, ROBOT_JOINT_NAMES order)
  iiwa_command_receiver / allegro_command_receiver
      lcmt_*_command -> position (validated, clamped, watchdog)
      position -> desired_state [q_cmd, 0] -> controller (sim/controllers.py)
  iiwa_status_sender / allegro_status_sender / object_state_sender / contact_summary_sender
      -> IIWA_STATUS (200 Hz), ALLEGRO_STATUS (~333 Hz), OBJECT_STATE (100 Hz),
         CONTACT_SUMMARY (100 Hz; hand-object contacts from sim.measures)
  with a Meshcat: the scene, its collision geometry (hidden), and the contact
  display of sim/contact_display.py (force arrows, digit halos, force bar)

Command sources (`command_source`):
  "lcm"    the simulation's own LCM handle (on `lcm`'s URL) runs on a thread
           of its own and takes each IIWA_COMMAND / ALLEGRO_COMMAND the moment
           it arrives (lcm_interface.LcmReceiveThread); the receivers read the
           newest at their tick (teleoperation). Bytes that do not decode are
           counted (`rejected_decode`), never raised inside the simulator.
           Use `run_paced(duration)` to pace sim time to wall time, and
           `close()` to stop the receive thread.
  "queue"  no subscribers: `advance_to(t, messages)` applies each message at
           sim time utime * 1e-6 s (as fast as possible). The same message
           log gives a bit-identical trajectory on every run (replay,
           experiments, tests).
Status messages are published on `lcm` (if given) in both modes, at sim-time
periods; `status_ports(config.lcm)` names the diagram output port of each
status channel (what replays and the golden recorder evaluate).
"""

from __future__ import annotations

import dataclasses as dc
import logging
import time

import numpy as np

from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES, ROBOT_JOINT_NAMES

from .config import LcmConfig, SimConfig
from .contact_display import add_contact_display
from .controllers import actuation_map, add_controller, state_map
from .lcm_interface import (
    AllegroCommandReceiver,
    AllegroStatusSender,
    CommandInbox,
    ContactSummarySender,
    IiwaCommandReceiver,
    IiwaStatusSender,
    LcmReceiveThread,
    ObjectStateSender,
    command_inbox_source,
    empty_message,
)
from .scene import SceneHandles, add_scene, joint_limits

log = logging.getLogger(__name__)

COMMAND_SOURCES = ("lcm", "queue")


def status_ports(lc: LcmConfig) -> dict[str, str]:
    """Status channel (as configured) -> the name of the diagram output port carrying its message."""
    return {
        lc.channels.iiwa_status: "iiwa_status",
        lc.channels.allegro_status: "allegro_status",
        lc.channels.object_state: "object_state",
        lc.channels.contact_summary: "contact_summary",
    }


def _instance_to_names(plant, instance, names) -> np.ndarray:
    """M (len(names) x nu_instance): actuator-index-ordered vector of `instance` -> `names` order."""
    starts = [plant.get_joint_actuator(i).input_start() for i in plant.GetJointActuatorIndices(instance)]
    return actuation_map(plant, names).T[:, starts]


@dc.dataclass
class SimulationServer:
    """A built simulation: diagram, simulator and handles, with both clocks."""

    config: SimConfig
    diagram: object
    simulator: object
    handles: SceneHandles
    iiwa_receiver: object
    allegro_receiver: object
    command_source: str
    build_time_s: float
    control_plant: object
    meshcat: object = None
    _channels: dict = dc.field(default_factory=dict)
    late_messages: int = 0
    # lcm mode: the newest command of each channel, and the thread that fills it.
    _inbox: CommandInbox | None = None
    _receive: LcmReceiveThread | None = None
    # A default context of the diagram (queue mode), what reset() restores.
    _default_context: object = None
    # Looked up once: the plant's context in the simulator's, and frames by (name, model instance).
    _plant_context: object = None
    _frames: dict = dc.field(default_factory=dict)

    @property
    def context(self):
        return self.simulator.get_mutable_context()

    @property
    def plant(self):
        return self.handles.plant

    @property
    def plant_context(self):
        """The plant's context within the simulator's (looked up once: the simulator keeps its context)."""
        if self._plant_context is None:
            self._plant_context = self.plant.GetMyContextFromRoot(self.context)
        return self._plant_context

    @property
    def time(self) -> float:
        """Current sim time [s]."""
        return self.context.get_time()

    def state(self) -> np.ndarray:
        """The plant's full state [q; v] (plant order) — what determinism tests compare."""
        return np.array(self.plant.GetPositionsAndVelocities(self.plant_context))

    def robot_state(self) -> np.ndarray:
        """[q (23) rad; v (23) rad/s] in ROBOT_JOINT_NAMES order."""
        return state_map(self.plant) @ self.state()

    def object_pose(self, name: str):
        """X_WO (RigidTransform) of object `name`."""
        return self.plant.EvalBodyPoseInWorld(self.plant_context, self.handles.object_bodies[name])

    def object_velocity(self, name: str):
        """V_WO (SpatialVelocity) of object `name` [rad/s, m/s]."""
        return self.plant.EvalBodySpatialVelocityInWorld(self.plant_context, self.handles.object_bodies[name])

    def frame_pose(self, frame_name: str, model=None):
        """X_WF of a plant frame."""
        frame = self._frames.get((frame_name, model))
        if frame is None:
            plant = self.plant
            frame = plant.GetFrameByName(frame_name) if model is None else plant.GetFrameByName(frame_name, model)
            self._frames[(frame_name, model)] = frame
        return frame.CalcPoseInWorld(self.plant_context)

    def counters(self) -> dict[str, dict]:
        """Receiver counters (accepted/rejected/clamped/watchdog_timeouts/mode) per robot.

        In lcm mode each robot also has `rejected_decode`: messages that did not decode.
        """
        out = {
            "iiwa": self.iiwa_receiver.counters(self.iiwa_receiver.GetMyContextFromRoot(self.context)),
            "allegro": self.allegro_receiver.counters(self.allegro_receiver.GetMyContextFromRoot(self.context)),
            "late_messages": self.late_messages,
        }
        if self._inbox is not None:
            for robot, channel in _command_channels(self.config.lcm):
                out[robot]["rejected_decode"] = self._inbox.rejected_decode[channel]
        return out

    def close(self) -> None:
        """Stop the receive thread (lcm mode); the simulation itself stays usable."""
        if self._receive is not None:
            self._receive.stop()

    def reset(self, object_offsets: dict[str, tuple[float, float, float]] | None = None) -> None:
        """Queue mode: back to the state just after the build, objects moved by `object_offsets` [m, in W].

        Time, state and parameters come from a default context and the command inputs hold empty
        (utime 0) messages again, so a reset simulation runs exactly as a newly built one with the
        objects placed at their default pose plus the offset (the experiment reuses one build per
        worker and scene). The caller sets joint angles, then calls simulator.Initialize().
        """
        if self.command_source != "queue":
            raise RuntimeError("reset needs command_source='queue'")
        from pydrake.math import RigidTransform

        self.context.SetTimeStateAndParametersFrom(self._default_context)
        for channel, fixed in self._channels.items():
            self.apply_message(channel, empty_message(type(fixed.GetMutableData().get_value())))
        self.late_messages = 0
        for name, offset in (object_offsets or {}).items():
            body = self.handles.object_bodies[name]
            X = self.plant.GetDefaultFloatingBaseBodyPose(body)
            moved = RigidTransform(X.rotation(), X.translation() + np.asarray(offset, float))
            self.plant.SetFloatingBaseBodyPoseInWorldFrame(self.plant_context, body, moved)

    def apply_message(self, channel: str, msg) -> None:
        """Queue mode: make `msg` the current message of its command channel (now).

        The server keeps a reference to `msg` (no copy): do not mutate it afterwards.
        """
        if self.command_source != "queue":
            raise RuntimeError("apply_message needs command_source='queue'")
        fixed = self._channels.get(channel)
        if fixed is None:
            raise KeyError(f"not a command channel: {channel!r} (have {sorted(self._channels)})")
        # In-place update of the fixed input value (FixValue would deep-copy the message).
        fixed.GetMutableData().set_value(msg)

    def advance_to(self, t: float, messages=()) -> None:
        """Queue mode: simulate to sim time t [s], applying (channel, msg) at msg.utime.

        Messages are applied in order of utime (stable for equal utimes); one
        whose utime is already past is applied now and counted as late. A
        receiver sees it at its next update tick (lcm.*_command_period) at or
        after that time.
        """
        pending = sorted(messages, key=lambda cm: cm[1].utime)
        for channel, msg in pending:
            t_msg = msg.utime * 1e-6
            if t_msg > t:
                raise ValueError(f"message at utime {msg.utime} is after the target time {t} s")
            if t_msg > self.time:
                self.simulator.AdvanceTo(t_msg)
            elif t_msg < self.time - 1e-9:
                self.late_messages += 1
            self.apply_message(channel, msg)
        if t > self.time:
            self.simulator.AdvanceTo(t)

    def run_paced(self, duration: float, realtime_rate: float = 1.0) -> float:
        """Simulate `duration` s of sim time paced to wall time; returns the wall time [s]."""
        self.simulator.set_target_realtime_rate(realtime_rate)
        start = time.perf_counter()
        try:
            self.simulator.AdvanceTo(self.time + duration)
        finally:
            self.simulator.set_target_realtime_rate(0.0)
        return time.perf_counter() - start


def build_simulation(
    config: SimConfig,
    lcm=None,
    meshcat=None,
    *,
    command_source: str = "queue",
    listeners: dict | None = None,
) -> SimulationServer:
    """Build the diagram and an initialized Simulator (in lcm mode, receiving).

    lcm: a pydrake DrakeLcm (needed for command_source="lcm"; optional for
    "queue", where it only receives the status messages). meshcat: a
    pydrake Meshcat to draw the scene in, or None for no visualization.
    listeners (lcm mode): {channel: handler(channel, data, received_utime)}
    called on the receive thread for every message on channel, the command
    channels included (after the command is current).
    Steps, in order: scene and controller, measured state, command receivers,
    status senders, command inputs (LCM subscribers or exported ports), status
    publishers, Meshcat, then the simulator.
    """
    from pydrake.systems.framework import DiagramBuilder

    _check_command_source(command_source, lcm)
    start = time.perf_counter()
    builder = DiagramBuilder()
    handles = add_scene(builder, config)
    controller = add_controller(builder, handles, config)
    split = _add_robot_state(builder, handles.plant, controller)
    receivers = _add_command_receivers(builder, handles.plant, config.lcm, split, controller)
    senders = _add_status_senders(builder, handles, split, receivers)
    inbox, receive = _add_command_inputs(builder, config.lcm, command_source, lcm, receivers, listeners or {})
    if lcm is not None:
        _add_status_publishers(builder, config.lcm, lcm, senders)
    if meshcat is not None:
        _add_meshcat(builder, handles, meshcat)
    server = _make_server(builder, config, handles, receivers, controller, command_source, meshcat, inbox)
    if receive is not None:
        server._receive = receive
        receive.start()
    server.build_time_s = time.perf_counter() - start
    log.info("built simulation in %.3f s (%s, %s)", server.build_time_s, config.controller.type, command_source)
    return server


def _check_command_source(command_source: str, lcm) -> None:
    if command_source not in COMMAND_SOURCES:
        raise ValueError(f"command_source {command_source!r} not in {COMMAND_SOURCES}")
    if command_source == "lcm" and lcm is None:
        raise ValueError("command_source='lcm' needs an lcm (pydrake DrakeLcm)")
    if command_source == "lcm" and not lcm.get_lcm_url().startswith("udpm://"):
        raise ValueError(
            f"command_source='lcm' receives on a handle of its own, so it needs a udpm:// URL, not "
            f"{lcm.get_lcm_url()!r} (a memq:// queue is private to each handle)"
        )


def _add_robot_state(builder, plant, controller):
    """robot_state (the 46-vector in ROBOT_JOINT_NAMES order) into the controller; returns its split
    into arm q, hand q, arm v, hand v (Demultiplexer outputs 0..3)."""
    from pydrake.systems.primitives import Demultiplexer, MatrixGain

    n_arm, n_hand = len(IIWA_JOINT_NAMES), len(ALLEGRO_JOINT_NAMES)
    robot_state = builder.AddNamedSystem("robot_state", MatrixGain(state_map(plant)))
    builder.Connect(plant.get_state_output_port(), robot_state.get_input_port())
    builder.Connect(robot_state.get_output_port(), controller.estimated_state)
    split = builder.AddNamedSystem("robot_state_split", Demultiplexer([n_arm, n_hand, n_arm, n_hand]))
    builder.Connect(robot_state.get_output_port(), split.get_input_port())
    return split


def _add_command_receivers(builder, plant, lc: LcmConfig, split, controller) -> dict:
    """The iiwa and Allegro command receivers, their positions muxed into the controller's desired state
    [q_cmd; 0]; returns {"iiwa": receiver, "allegro": receiver}."""
    from pydrake.systems.primitives import MatrixGain, Multiplexer

    receivers = {
        "iiwa": IiwaCommandReceiver(*joint_limits(plant, IIWA_JOINT_NAMES), period=lc.iiwa_command_period,
                                    watchdog_timeout=lc.watchdog_timeout),
        "allegro": AllegroCommandReceiver(*joint_limits(plant, ALLEGRO_JOINT_NAMES),
                                          period=lc.allegro_command_period, watchdog_timeout=lc.watchdog_timeout),
    }  # fmt: skip
    for port, rx in enumerate(receivers.values()):
        builder.AddSystem(rx)
        builder.Connect(split.get_output_port(port), rx.GetInputPort("position_measured"))
    q_cmd = builder.AddNamedSystem("position_command", Multiplexer([len(IIWA_JOINT_NAMES), len(ALLEGRO_JOINT_NAMES)]))
    for port, rx in enumerate(receivers.values()):
        builder.Connect(rx.GetOutputPort("position"), q_cmd.get_input_port(port))
    n = len(ROBOT_JOINT_NAMES)
    to_desired = builder.AddNamedSystem(
        "desired_state_from_position", MatrixGain(np.vstack([np.eye(n), np.zeros((n, n))]))
    )
    builder.Connect(q_cmd.get_output_port(), to_desired.get_input_port())
    builder.Connect(to_desired.get_output_port(), controller.desired_state)
    return receivers


def _add_status_senders(builder, handles, split, receivers: dict) -> dict:
    """The four status senders, their outputs exported under the names of `status_ports`; returns
    {"iiwa_status": sender, "allegro_status": ..., "object_state": ..., "contact_summary": ...}."""
    from pydrake.systems.primitives import MatrixGain

    plant = handles.plant
    senders = {"iiwa_status": builder.AddSystem(IiwaStatusSender()),
               "allegro_status": builder.AddSystem(AllegroStatusSender())}  # fmt: skip
    for tx, rx, q_port, v_port, instance, names in (
        (senders["iiwa_status"], receivers["iiwa"], 0, 2, handles.iiwa, IIWA_JOINT_NAMES),
        (senders["allegro_status"], receivers["allegro"], 1, 3, handles.hand, ALLEGRO_JOINT_NAMES),
    ):
        builder.Connect(rx.GetOutputPort("position"), tx.GetInputPort("position_commanded"))
        builder.Connect(split.get_output_port(q_port), tx.GetInputPort("position_measured"))
        builder.Connect(split.get_output_port(v_port), tx.GetInputPort("velocity_estimated"))
        torque = builder.AddSystem(MatrixGain(_instance_to_names(plant, instance, names)))
        builder.Connect(plant.get_net_actuation_output_port(instance), torque.get_input_port())
        builder.Connect(torque.get_output_port(), tx.GetInputPort("torque_commanded"))
        if instance == handles.iiwa:
            builder.Connect(rx.GetOutputPort("position"), tx.GetInputPort("position_ipo"))
            builder.Connect(torque.get_output_port(), tx.GetInputPort("torque_measured"))
    objects_tx = senders["object_state"] = builder.AddSystem(ObjectStateSender(plant, handles.object_bodies))
    builder.Connect(plant.get_body_poses_output_port(), objects_tx.GetInputPort("body_poses"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(), objects_tx.GetInputPort("body_spatial_velocities"))
    contacts_tx = senders["contact_summary"] = builder.AddSystem(
        ContactSummarySender(plant, handles.hand, handles.object_bodies)
    )
    builder.Connect(plant.get_contact_results_output_port(), contacts_tx.GetInputPort("contact_results"))
    for port_name, tx in senders.items():
        builder.ExportOutput(tx.get_output_port(0), port_name)
    return senders


def _command_channels(lc: LcmConfig) -> tuple[tuple[str, str], ...]:
    """(robot, its command channel as configured) for "iiwa" and "allegro"."""
    return (("iiwa", lc.channels.iiwa_command), ("allegro", lc.channels.allegro_command))


def _add_command_inputs(builder, lc: LcmConfig, command_source: str, lcm, receivers: dict, listeners: dict):
    """lcm: the command inbox feeding the receivers and the receive thread that fills it (not started),
    returned as (inbox, thread). queue: the receivers' inputs exported as iiwa_command / allegro_command,
    returned as (None, None)."""
    from drake import lcmt_allegro_command, lcmt_iiwa_command

    if command_source != "lcm":
        for robot, rx in receivers.items():
            builder.ExportInput(rx.get_input_port(0), f"{robot}_command")
        return None, None
    types = {"iiwa": lcmt_iiwa_command, "allegro": lcmt_allegro_command}
    commands = dict(_command_channels(lc))
    inbox = CommandInbox({commands[robot]: types[robot] for robot in commands})
    source = builder.AddSystem(command_inbox_source(inbox, {commands[r]: f"{r}_command" for r in commands}))
    for robot in commands:
        builder.Connect(source.GetOutputPort(f"{robot}_command"), receivers[robot].get_input_port(0))
    receive = LcmReceiveThread(lcm.get_lcm_url())
    for channel in {*commands.values(), *listeners}:
        receive.subscribe(channel, _receipt_handler(inbox, channel, listeners.get(channel)))
    return inbox, receive


def _receipt_handler(inbox: CommandInbox, channel: str, listener):
    """The receive thread's handler of `channel`: a command into the inbox first, then `listener`."""
    command = channel in inbox.channels

    def handle(ch, data, received_utime):
        if command:
            inbox.put(ch, data)
        if listener is not None:
            listener(ch, data, received_utime)

    return handle


def _add_status_publishers(builder, lc: LcmConfig, lcm, senders: dict) -> None:
    """An LcmPublisherSystem per status channel, at its configured sim-time period."""
    from drake import lcmt_allegro_status, lcmt_iiwa_status
    from pydrake.systems.lcm import LcmPublisherSystem

    from synteleop_lcm import contact_summary_t, object_state_t

    for channel, msg_type, port_name, publish_period in (
        (lc.channels.iiwa_status, lcmt_iiwa_status, "iiwa_status", lc.iiwa_status_period),
        (lc.channels.allegro_status, lcmt_allegro_status, "allegro_status", lc.allegro_status_period),
        (lc.channels.object_state, object_state_t, "object_state", lc.object_state_period),
        (lc.channels.contact_summary, contact_summary_t, "contact_summary", lc.contact_summary_period),
    ):
        pub = builder.AddSystem(LcmPublisherSystem.Make(channel, msg_type, lcm, publish_period=publish_period))
        builder.Connect(senders[port_name].get_output_port(0), pub.get_input_port())


def _add_meshcat(builder, handles, meshcat) -> None:
    """The scene (30 Hz), its collision geometry (hidden) and the contact display on `meshcat`."""
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role

    MeshcatVisualizer.AddToBuilder(
        builder, handles.scene_graph, meshcat, MeshcatVisualizerParams(publish_period=1 / 30)
    )
    MeshcatVisualizer.AddToBuilder(
        builder,
        handles.scene_graph,
        meshcat,
        MeshcatVisualizerParams(role=Role.kProximity, prefix="collision", visible_by_default=False),
    )
    add_contact_display(builder, handles, meshcat)
    log.info("Meshcat: %s", meshcat.web_url())


def _make_server(builder, config, handles, receivers, controller, command_source, meshcat, inbox):
    """Build the diagram and its Simulator; in queue mode, fix each command input to a message updated in place."""
    from drake import lcmt_allegro_command, lcmt_iiwa_command
    from pydrake.systems.analysis import Simulator

    diagram = builder.Build()
    diagram.set_name("synteleop_sim")
    simulator = Simulator(diagram)
    server = SimulationServer(
        config=config,
        diagram=diagram,
        simulator=simulator,
        handles=handles,
        iiwa_receiver=receivers["iiwa"],
        allegro_receiver=receivers["allegro"],
        command_source=command_source,
        build_time_s=0.0,
        control_plant=controller.control_plant,
        meshcat=meshcat,
        _channels={},
        _inbox=inbox,
    )
    if command_source == "queue":
        channels = config.lcm.channels
        for channel, port, msg_type in (
            (channels.iiwa_command, diagram.GetInputPort("iiwa_command"), lcmt_iiwa_command),
            (channels.allegro_command, diagram.GetInputPort("allegro_command"), lcmt_allegro_command),
        ):
            server._channels[channel] = port.FixValue(simulator.get_mutable_context(), empty_message(msg_type))
        server._default_context = diagram.CreateDefaultContext()
    simulator.Initialize()
    return server
