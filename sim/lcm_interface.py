"""Hardware-style LCM interface systems: receivers and senders that never touch the network.

Like Drake's IiwaCommandReceiver / IiwaStatusSender, each system turns one
message type into named vector ports (or back); the command inbox and
LcmPublisherSystem sit beside them in the diagram (see sim/server.py).

Joint order of every array in every message and port:
  iiwa    IIWA_JOINT_NAMES     iiwa_joint_1 .. iiwa_joint_7
  Allegro ALLEGRO_JOINT_NAMES  joint_0 .. joint_15 (index 0-3, middle 4-7,
                               ring 8-11, thumb 12-15)
Units: positions rad, velocities rad/s, torques N m, utime microseconds.

Receiving (`LcmReceiveThread`, `CommandInbox`, `command_inbox_source`): the
simulation's own LCM handle runs on its own thread and decodes each command as
it arrives; the diagram's receivers read the newest one at their tick. Bytes on
a command channel that do not decode as its type (garbage, truncated, wrong
fingerprint) are counted (`rejected_decode`) and logged, and the previous
message stays current; they never raise inside the simulator.

Command validation (in the receivers): a message with the wrong num_joints or
array length, or any NaN/inf position, is REJECTED (the previous target is
kept); finite positions outside the joint limits are CLAMPED into them. Both
are counted (`counters(context)`) and logged (first few, then every 100th).
The torque fields of the command messages are ignored (position control).

Watchdog: until the first valid command, and whenever no valid command has
arrived for `watchdog_timeout` s of sim time, the target is the measured
posture latched at that moment (no jump: the robot is already there), clipped
into the joint limits like every other target. A new
valid command takes over immediately.
"""

from __future__ import annotations

import functools
import logging
import threading
import time

import numpy as np

from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES

log = logging.getLogger(__name__)

# Indices into the receiver's "meta" discrete state. The last utime is kept as two exact
# 32-bit halves (a double holds integers exactly only up to 2**53).
_T_LAST, _UTIME_HI, _UTIME_LO, _MODE, _ACCEPTED, _REJECTED, _CLAMPED, _TIMEOUTS = range(8)
_N_META = 8
# Receiver modes.
MODE_HOLD_INITIAL, MODE_COMMANDED, MODE_HOLD_WATCHDOG = 0.0, 1.0, 2.0


def _utime_halves(utime: int) -> tuple[float, float]:
    """The 64 bits of utime as two floats, each exact (high and low 32 bits)."""
    u = int(utime) & 0xFFFF_FFFF_FFFF_FFFF
    return float(u >> 32), float(u & 0xFFFF_FFFF)


# Over 80 lines only as the body of the class it builds (each method is short): the class is defined
# inside a function so that importing this module needs no pydrake.
@functools.cache
def _receiver_class():
    """The CommandReceiver LeafSystem class (built lazily so importing needs no pydrake)."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

    class CommandReceiver(LeafSystem):
        """Message -> `position` [rad] with validation, clamping and a watchdog.

        Ports: input `<message type name>` (abstract), input `position_measured`
        (n, rad); output `position` (n, rad). Updates every `period` s.
        """

        def __init__(self, message_type, joint_names, lower, upper, *, period, watchdog_timeout, label):
            super().__init__()
            self._names = tuple(joint_names)
            self._n = len(self._names)
            self._lower = np.asarray(lower, float)
            self._upper = np.asarray(upper, float)
            self._timeout = float(watchdog_timeout)
            self._label = label
            empty = message_type()
            empty.utime = 0
            self._msg_port = self.DeclareAbstractInputPort(message_type.__name__, AbstractValue.Make(empty))
            self._measured_port = self.DeclareVectorInputPort("position_measured", BasicVector(self._n))
            self._position = self.DeclareDiscreteState(self._n)
            self._meta = self.DeclareDiscreteState(_N_META)
            self.DeclareStateOutputPort("position", self._position)
            self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
            self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
            self._EventStatus = EventStatus
            # Optional observer, called as on_accept(utime) the moment a new valid command becomes the
            # position target (for wall-clock latency measurement only; it must not touch the context).
            self.on_accept = None

        @property
        def joint_names(self) -> tuple[str, ...]:
            return self._names

        def _initialize(self, context, discrete_state):
            q = self._measured_port.Eval(context)
            discrete_state.get_mutable_vector(self._position).SetFromVector(self._within_limits(q))
            discrete_state.get_mutable_vector(self._meta).SetFromVector(np.zeros(_N_META))
            return self._EventStatus.Succeeded()

        def _within_limits(self, q) -> np.ndarray:
            """The measured posture as a target: the plant may sit a hair (~1e-12 rad) outside a limit."""
            return np.clip(np.asarray(q, float), self._lower, self._upper)

        def validate(self, msg) -> tuple[np.ndarray | None, str, int]:
            """(clamped positions or None, reason if rejected, number of clamped joints)."""
            if msg.num_joints != self._n or len(msg.joint_position) != self._n:
                return None, f"num_joints={msg.num_joints}, len={len(msg.joint_position)}, want {self._n}", 0
            q = np.asarray(msg.joint_position, float)
            if not np.isfinite(q).all():
                return None, "non-finite joint_position", 0
            clamped = np.clip(q, self._lower, self._upper)
            return clamped, "", int(np.count_nonzero(clamped != q))

        def _update(self, context, discrete_state):
            t = context.get_time()
            current = context.get_discrete_state(self._meta).value()
            msg = self._msg_port.Eval(context)
            utime_hi, utime_lo = _utime_halves(msg.utime)
            new_message = msg.utime != 0 and (utime_hi, utime_lo) != (current[_UTIME_HI], current[_UTIME_LO])
            if not new_message and not (current[_MODE] == MODE_COMMANDED and t - current[_T_LAST] > self._timeout):
                # Nothing to do (the common tick): discrete_state already holds the current values.
                return self._EventStatus.Succeeded()
            meta = np.array(current)
            position = discrete_state.get_mutable_vector(self._position)
            if new_message:
                meta[_UTIME_HI], meta[_UTIME_LO] = utime_hi, utime_lo
                q, reason, n_clamped = self.validate(msg)
                if q is None:
                    meta[_REJECTED] += 1
                    self._log_count(meta[_REJECTED], "rejected command (utime %d): %s", msg.utime, reason)
                else:
                    if n_clamped:
                        meta[_CLAMPED] += 1
                        self._log_count(
                            meta[_CLAMPED], "clamped %d joints into limits (utime %d)", n_clamped, msg.utime
                        )
                    meta[_ACCEPTED] += 1
                    meta[_T_LAST] = t
                    meta[_MODE] = MODE_COMMANDED
                    position.SetFromVector(q)
                    if self.on_accept is not None:
                        self.on_accept(int(msg.utime))
            if meta[_MODE] == MODE_COMMANDED and t - meta[_T_LAST] > self._timeout:
                meta[_MODE] = MODE_HOLD_WATCHDOG
                meta[_TIMEOUTS] += 1
                position.SetFromVector(self._within_limits(self._measured_port.Eval(context)))
                log.warning(
                    "%s: no valid command for %.3f s at t=%.3f s; holding measured posture",
                    self._label,
                    self._timeout,
                    t,
                )
            discrete_state.get_mutable_vector(self._meta).SetFromVector(meta)
            return self._EventStatus.Succeeded()

        def _log_count(self, count, fmt, *args):
            if count <= 5 or count % 100 == 0:
                log.warning("%s: " + fmt + " [#%d]", self._label, *args, int(count))

        def counters(self, context) -> dict[str, int | str]:
            """accepted / rejected / clamped / watchdog_timeouts counts and the current mode."""
            meta = context.get_discrete_state(self._meta).value()
            mode = {
                MODE_HOLD_INITIAL: "hold_initial",
                MODE_COMMANDED: "commanded",
                MODE_HOLD_WATCHDOG: "hold_watchdog",
            }[float(meta[_MODE])]
            return {
                "accepted": int(meta[_ACCEPTED]),
                "rejected": int(meta[_REJECTED]),
                "clamped": int(meta[_CLAMPED]),
                "watchdog_timeouts": int(meta[_TIMEOUTS]),
                "mode": mode,
            }

    return CommandReceiver


class CommandInbox:
    """The newest decoded message of each command channel, written by a receive thread, read by the diagram.

    `put` decodes on the caller's thread; bytes that do not decode are counted
    (`rejected_decode[channel]`) and logged, and the channel's current message
    stays. Until a message arrives a channel holds an empty one (utime 0: "no
    command yet" to the receivers). Storing a message is one reference
    assignment, atomic under the GIL, so readers never see half a message.
    """

    def __init__(self, message_types: dict[str, type]):
        self._types = dict(message_types)
        self._latest = {channel: empty_message(t) for channel, t in self._types.items()}
        self.rejected_decode = dict.fromkeys(self._types, 0)
        self.taken = dict.fromkeys(self._types, 0)

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(self._types)

    def put(self, channel: str, data: bytes) -> bool:
        """Decode `data` as `channel`'s type and make it current; False (counted, logged) if it does not decode."""
        try:
            message = self._types[channel].decode(data)
        except Exception as exc:  # noqa: BLE001 - any decoding failure is bad input, never fatal
            n = self.rejected_decode[channel] = self.rejected_decode[channel] + 1
            if n <= 5 or n % 1000 == 0:
                log.warning(
                    "%s: undecodable %d-byte message (%s) [#%d]", channel, len(data), str(exc) or type(exc).__name__, n
                )
            return False
        self._latest[channel] = message
        self.taken[channel] += 1
        return True

    def latest(self, channel: str):
        """The newest message of `channel` (the same object until a newer one arrives: do not mutate it)."""
        return self._latest[channel]


def empty_message(message_type):
    """A message of `message_type` with utime 0: the receivers treat it as "no command yet"."""
    msg = message_type()
    msg.utime = 0
    return msg


class LcmReceiveThread:
    """An LCM handle of the simulation's own, handled on a thread of its own.

    Each message is taken the moment it arrives, not when the simulator's step
    loop next looks: the thread blocks in the LCM handle (without the GIL) and
    calls the subscribed handlers, `handler(channel, data, received_utime)`,
    with the wall-clock receipt time [us]. Subscribe before `start`.
    """

    def __init__(self, url: str):
        import lcm

        self.url = url
        self._lcm = lcm.LCM(url)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def subscribe(self, channel: str, handler) -> None:
        if self._thread is not None or self._lcm is None:
            raise RuntimeError("subscribe before start() and stop()")

        def on_message(ch, data, handler=handler):
            handler(ch, data, time.time_ns() // 1000)

        if self._lcm.subscribe(channel, on_message) is None:
            raise OSError(f"LCM could not subscribe to {channel} on {self.url}")

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="sim-lcm-receive", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        failures = 0
        while not self._stop.is_set():
            try:
                self._lcm.handle_timeout(50)
            except Exception as exc:  # noqa: BLE001 - a signal, a socket error or a failing handler: never fatal
                failures += 1
                if failures <= 5 or failures % 1000 == 0:
                    log.warning("LCM receive thread: %s [#%d]; receiving on", str(exc) or type(exc).__name__, failures)
                self._stop.wait(0.001)  # no busy loop on an error that repeats

    def stop(self) -> None:
        """Stop the thread (within ~50 ms), wait for it, and let go of the handle (lcm-python has no close:
        its socket is released with the object)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._thread is None or not self._thread.is_alive():
            self._lcm = None


@functools.cache
def _inbox_source_class():
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import LeafSystem

    class CommandInboxSource(LeafSystem):
        """Ports: one abstract output per command channel, the inbox's newest message on it.

        The outputs depend on time (Drake's default, all sources), so a receiver that
        evaluates one at its tick gets the message that is newest then.
        """

        def __init__(self, inbox: CommandInbox, port_names: dict[str, str]):
            super().__init__()
            self._inbox = inbox
            for channel, name in port_names.items():
                model = AbstractValue.Make(inbox.latest(channel))
                self.DeclareAbstractOutputPort(name, model.Clone, functools.partial(self._calc, channel))

        def _calc(self, channel, _context, output):
            output.set_value(self._inbox.latest(channel))

    return CommandInboxSource


def command_inbox_source(inbox: CommandInbox, port_names: dict[str, str]):
    """The LeafSystem `command_inbox` feeding the receivers from `inbox`; `port_names`: channel -> output port."""
    system = _inbox_source_class()(inbox, port_names)
    system.set_name("command_inbox")
    return system


def IiwaCommandReceiver(lower, upper, *, period=0.001, watchdog_timeout=0.5):
    """lcmt_iiwa_command -> `position` (7, IIWA_JOINT_NAMES order, rad)."""
    from drake import lcmt_iiwa_command

    return _command_receiver(lcmt_iiwa_command, IIWA_JOINT_NAMES, "iiwa", lower, upper, period, watchdog_timeout)


def AllegroCommandReceiver(lower, upper, *, period=0.001, watchdog_timeout=0.5):
    """lcmt_allegro_command -> `position` (16, ALLEGRO_JOINT_NAMES order, rad)."""
    from drake import lcmt_allegro_command

    return _command_receiver(
        lcmt_allegro_command, ALLEGRO_JOINT_NAMES, "allegro", lower, upper, period, watchdog_timeout
    )


def _command_receiver(message_type, names, robot: str, lower, upper, period, watchdog_timeout):
    """The receiver system of `robot` ("iiwa", "allegro"), named `<robot>_command_receiver`."""
    label = f"{robot.capitalize()}CommandReceiver"
    system = _receiver_class()(
        message_type, names, lower, upper, period=period, watchdog_timeout=watchdog_timeout, label=label
    )
    system.set_name(f"{robot}_command_receiver")
    return system


def _status_sender(message_type, n, name, fields):
    """A LeafSystem with one vector input per `fields` entry and an abstract message output."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import BasicVector, LeafSystem

    class StatusSender(LeafSystem):
        def __init__(self):
            super().__init__()
            self._inputs = {}
            self._connected = None
            for port_name in fields:
                self._inputs[port_name] = self.DeclareVectorInputPort(port_name, BasicVector(n))
            self.DeclareAbstractOutputPort(
                message_type.__name__, lambda: AbstractValue.Make(message_type()), self._calc
            )

        def _calc(self, context, output):
            msg = message_type()
            msg.utime = int(round(context.get_time() * 1e6))
            msg.num_joints = n
            if self._connected is None:  # which inputs are connected is the diagram's, fixed once it is built
                self._connected = tuple(self._inputs[name].HasValue(context) for name in fields)
            for (port_name, field), connected in zip(fields.items(), self._connected, strict=True):
                setattr(msg, field, self._inputs[port_name].Eval(context).tolist() if connected else [0.0] * n)
            output.set_value(msg)

    system = StatusSender()
    system.set_name(name)
    return system


def IiwaStatusSender():
    """Vector ports (7, IIWA_JOINT_NAMES) -> lcmt_iiwa_status; utime = sim time [us].

    Inputs: position_commanded, position_measured, velocity_estimated,
    torque_commanded, torque_measured, torque_external (unconnected -> zeros).
    joint_position_ipo is the commanded position (no interpolator in sim).
    """
    from drake import lcmt_iiwa_status

    return _status_sender(
        lcmt_iiwa_status,
        7,
        "iiwa_status_sender",
        {
            "position_commanded": "joint_position_commanded",
            "position_measured": "joint_position_measured",
            "velocity_estimated": "joint_velocity_estimated",
            "position_ipo": "joint_position_ipo",
            "torque_commanded": "joint_torque_commanded",
            "torque_measured": "joint_torque_measured",
            "torque_external": "joint_torque_external",
        },
    )


def AllegroStatusSender():
    """Vector ports (16, ALLEGRO_JOINT_NAMES) -> lcmt_allegro_status; utime = sim time [us].

    Inputs: position_commanded, position_measured, velocity_estimated, torque_commanded.
    """
    from drake import lcmt_allegro_status

    return _status_sender(
        lcmt_allegro_status,
        16,
        "allegro_status_sender",
        {
            "position_commanded": "joint_position_commanded",
            "position_measured": "joint_position_measured",
            "velocity_estimated": "joint_velocity_estimated",
            "torque_commanded": "joint_torque_commanded",
        },
    )


def ObjectStateSender(plant, bodies: dict):
    """Plant body poses + spatial velocities -> object_state_t of the named free bodies (W)."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import LeafSystem

    from synteleop_lcm import object_state_t

    names = list(bodies)
    indices = [int(bodies[n].index()) for n in names]

    class Sender(LeafSystem):
        def __init__(self):
            super().__init__()
            self._poses = self.DeclareAbstractInputPort("body_poses", plant.get_body_poses_output_port().Allocate())
            self._velocities = self.DeclareAbstractInputPort(
                "body_spatial_velocities", plant.get_body_spatial_velocities_output_port().Allocate()
            )
            self.DeclareAbstractOutputPort("object_state_t", lambda: AbstractValue.Make(object_state_t()), self._calc)

        def _calc(self, context, output):
            poses = self._poses.Eval(context)
            velocities = self._velocities.Eval(context)
            msg = object_state_t()
            msg.utime = int(round(context.get_time() * 1e6))
            msg.num_objects = len(names)
            msg.name = list(names)
            msg.position = [poses[i].translation().tolist() for i in indices]
            msg.quaternion = [poses[i].rotation().ToQuaternion().wxyz().tolist() for i in indices]
            msg.linear_velocity = [velocities[i].translational().tolist() for i in indices]
            msg.angular_velocity = [velocities[i].rotational().tolist() for i in indices]
            output.set_value(msg)

    system = Sender()
    system.set_name("object_state_sender")
    return system


def ContactSummarySender(plant, hand_instance, bodies: dict):
    """The plant's contact results -> contact_summary_t of the hand on each named free body.

    Input `contact_results` (abstract ContactResults, from the plant); output
    `contact_summary_t`, utime = sim time [us]. The contacts, digits, normal
    forces [N] and the grasp verdict are sim.measures' (hand_contacts_in, grasped).
    """
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import LeafSystem

    from . import measures

    names = list(bodies)
    links = measures.hand_link_names(plant, hand_instance)

    class Sender(LeafSystem):
        def __init__(self):
            super().__init__()
            self._results = self.DeclareAbstractInputPort(
                "contact_results", plant.get_contact_results_output_port().Allocate()
            )
            self.DeclareAbstractOutputPort(
                "contact_summary_t", lambda: AbstractValue.Make(contact_summary_message(0, {})), self._calc
            )

        def _calc(self, context, output):
            results = self._results.Eval(context)
            contacts = {n: measures.hand_contacts_in(plant, results, hand_instance, bodies[n], links) for n in names}
            output.set_value(contact_summary_message(int(round(context.get_time() * 1e6)), contacts))

    system = Sender()
    system.set_name("contact_summary_sender")
    return system


def contact_summary_message(utime: int, contacts: dict):
    """contact_summary_t of {object name: sim.measures.HandContacts} at `utime` [us]."""
    from synteleop_lcm import contact_summary_t

    from .measures import DIGIT_NAMES, grasped

    msg = contact_summary_t()
    msg.utime = int(utime)
    msg.digit_names = list(DIGIT_NAMES)
    msg.num_objects = len(contacts)
    msg.object = list(contacts)
    values = list(contacts.values())
    msg.num_digits = [len(c.digits) for c in values]
    msg.digits = [" ".join(c.digits) for c in values]
    msg.touching = [[d in c.digits for d in DIGIT_NAMES] for c in values]
    msg.normal_force = [list(c.force_per_digit) for c in values]
    msg.total_normal_force = [c.total_normal_force for c in values]
    msg.grasped = [grasped(c) for c in values]
    return msg
