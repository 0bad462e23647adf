"""A closed-loop human operator: one recorded reach-and-grasp movement, replayed by a person watching the robot.

Pure numpy: no Drake, no LCM, no I/O. The trial loop (synteleop.tools.deterministic)
feeds it, every status period, what the operator page shows (`Seen`); it
answers 20 human joint angles [rad] for each camera frame, which the synthetic
hand renders as landmarks. It reads the page only after a visuomotor delay
(`delay_s`, 0.2 s by default: the time visual feedback needs to change an
ongoing hand movement, 190-260 ms in Keele & Posner 1968, J. Exp. Psychol.
77(1):155-158), and never reads friction, mass, undrawn forces or future
states.

The rules (the README has them in words):
1. Keep the hand open until the page shows the arm holding at the grasp (or,
   with `start_phase: approach`, making its last approach to it): with
   `hold_open`, our open hand (synthetic_hand.POSTURES["open"]), else the
   movement's first sample (the glove's resting posture, whose flexion is
   far from open for some subjects: subject 5's index MCP reads 0.86 rad).
   Then play the movement from its first sample.
2. Play the recorded movement: its shape (every joint's path, hence its
   synergy content) is kept; only how far (`amplitude`, the scale of the
   excursion from the first sample, or with `amplitude_from: open` from our
   open hand, of every joint that closes during the movement: flexion, thumb
   opposition; a person closing harder does not extend the joints that
   extend) and how fast change. With `thumb_first`,
   the thumb's part (its four joints) plays first, over `thumb_s` (with
   `thumb_pace: even` along its recorded path at an even speed), and the
   fingers' part follows, over `grasp_s`, once the thumb touches or can close
   no further: a person grasping from above places the thumb on the near side
   before the fingers hook over the far side, which keeps the fingers from
   pushing the object out from under the palm. Each part plays to its end
   whether or not a grasp is seen (a big object touched at once by the thumb
   and a finger's base is still wrapped by the fingers).
3. While the page does not show a grasp (the thumb and a finger touching the
   object), keep closing what does not touch yet: after the movement has
   played out, the fingers' amplitude grows at `close_rate` per second until a
   finger touches, and the thumb's (a second amplitude for the thumb's four
   joints) until the thumb touches: "turn the thumb in". With
   `close_each_finger`, each finger closes further on its own until it is
   seen touching (the little finger with the ring, which the Allegro lacks),
   also once a grasp is seen: the fingers still in the air wrap the object.
4. Once a grasp is seen, squeeze: both amplitudes grow by `squeeze` over
   `squeeze_s`, then hold.
5. While the arm rises, if the object is seen to move in the palm by more than
   `slip_m` since the grasp was squeezed, squeeze again (`slip_squeeze`).
6. Every posture is clipped to the human joint ranges given (the glove data's
   range over all subjects and samples; see human_grasps.human_ranges).
7. With `choose_by_size`, the movement played is chosen by what the page shows
   of the object, its size: one of the drawn subject's recorded movements whose
   hand ends at least as open (human_grasps.final_apertures) as the object is
   wide (sim.objects.visible_width), a grasp made on an object at least that
   big; the trial loop chooses it (tools/experiment.py).
8. With `choose_opposed`, only movements in which the thumb turns toward
   opposition (its CMC rotation ends more than `opposed_rad` beyond where it
   starts, human_grasps.thumb_turns) are played: a person lifting an object
   opposes the thumb to the fingers. Rules 7 and 8 together; if no movement of
   the subject passes both, rule 7's choice; if none passes rule 7, any.
"""

import dataclasses

import numpy as np

from .joints import FINGERS, HUMAN_JOINT_NAMES
from .synthetic_hand import POSTURES

ARM_PHASES = ("wait", "descend", "approach", "hold", "rise", "done")
# The human joints of the thumb; the operator closes the thumb and the fingers each until they touch.
THUMB = np.array([n.startswith("thumb_") for n in HUMAN_JOINT_NAMES])
# Each human joint's finger (its index in FINGERS), -1 for the thumb's; and the page's digit of each finger
# (the Allegro has no little finger: the human little finger closes with the ring).
FINGER_OF_JOINT = np.array(
    [-1 if n.startswith("thumb_") else FINGERS.index(n.split("_")[0]) for n in HUMAN_JOINT_NAMES]
)
DIGIT_OF_FINGER = ("index", "middle", "ring", "ring")


@dataclasses.dataclass
class VisualFeedbackConfig:
    """Parameters of the closed-loop operator, the same for every object. Times [s], lengths [m]."""

    delay_s: float = 0.2
    # The arm phase the page must show before the hand starts closing: "approach" (the last 6 cm down) or "hold".
    start_phase: str = "hold"
    # Rule 1: until closing starts, hold our open hand (True) or the movement's first sample (False).
    hold_open: bool = False
    # Rules 2-5: amplitude scales each joint's excursion from the movement's first sample ("first") or from
    # our open hand ("open", the posture a person holding the hand open closes from).
    amplitude_from: str = "first"
    grasp_s: float = 1.0
    # Playing the thumb's part [s] (0: grasp_s, like the fingers' part).
    thumb_s: float = 0.0
    thumb_first: bool = True
    # Rule 7: play one of the drawn subject's movements whose hand ends at least as open as the object is wide.
    choose_by_size: bool = False
    # Rule 8: play only movements whose thumb CMC rotation ends more than opposed_rad [rad] beyond its start.
    choose_opposed: bool = False
    opposed_rad: float = 0.05
    # How the thumb's part is timed: "recorded" (the movement's own timing) or "even" (along its recorded
    # path at an even speed: the same path, every stretch of it given time in proportion to its length).
    thumb_pace: str = "recorded"
    close_rate: float = 1.0
    # Rule 3 for the fingers: each finger closes further until it is seen touching (True), or all of them
    # until any one is (False).
    close_each_finger: bool = False
    max_amplitude: float = 3.0
    squeeze: float = 0.3
    squeeze_s: float = 0.3
    slip_m: float = 0.005
    slip_squeeze: float = 0.2

    def validate(self) -> None:
        for name in ("delay_s", "grasp_s", "squeeze_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.start_phase not in ("approach", "hold"):
            raise ValueError(f"start_phase must be 'approach' or 'hold', got {self.start_phase!r}")
        if self.amplitude_from not in ("first", "open"):
            raise ValueError(f"amplitude_from must be 'first' or 'open', got {self.amplitude_from!r}")
        if self.thumb_pace not in ("recorded", "even"):
            raise ValueError(f"thumb_pace must be 'recorded' or 'even', got {self.thumb_pace!r}")
        if self.delay_s < 0.2:
            raise ValueError(f"delay_s must be at least a human visuomotor delay (0.2 s), got {self.delay_s}")
        if not self.max_amplitude >= 1.0:
            raise ValueError(f"max_amplitude must be >= 1, got {self.max_amplitude}")
        for name in ("close_rate", "squeeze", "slip_m", "slip_squeeze", "thumb_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class Seen:
    """What the operator page shows at sim time t [s].

    arm_phase: the scripted arm's phase ("wait", "descend", "approach", "hold", "rise", "done");
    digits: the digits drawn touching the object; force_n: the total drawn normal force [N];
    p_HO: the object's position in the hand frame [m] (its drawn pose against the palm).
    """

    t: float
    arm_phase: str
    digits: tuple[str, ...] = ()
    force_n: float = 0.0
    p_HO: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def thumb(self) -> bool:
        return "thumb" in self.digits

    @property
    def finger(self) -> bool:
        return any(d in self.digits for d in ("index", "middle", "ring"))

    @property
    def grasp(self) -> bool:
        return self.thumb and self.finger


class VisualFeedbackOperator:
    """Script t [s] -> 20 human angles [rad] for one (n, 20) movement, steered by what it has seen.

    Call observe(seen) with every new page state in time order, and the operator at non-decreasing t.
    `lower`, `upper` (20,): the human joint ranges [rad].
    """

    def __init__(self, movement: np.ndarray, config: VisualFeedbackConfig, lower: np.ndarray, upper: np.ndarray):
        self.movement = np.asarray(movement, dtype=float)
        self.config = config
        self.lower, self.upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        self._phases = np.linspace(0.0, 1.0, self.movement.shape[0])
        self._reference = POSTURES["open"] if config.amplitude_from == "open" else self.movement[0]
        self._closing = self.movement[-1] > self._reference
        self._thumb_phases = _even_phases(self.movement[:, THUMB]) if config.thumb_pace == "even" else self._phases
        self._pending: list[Seen] = []
        self._seen: Seen | None = None
        self._fingers_go = False
        self._t = None
        self._start_t = None
        self.thumb_phase = 0.0
        self.finger_phase = 0.0
        self.amplitude = 1.0
        self.thumb_amplitude = 1.0
        # close_each_finger: what each finger (FINGERS order) has closed further on its own, on top of amplitude.
        self.finger_extra = np.zeros(len(FINGERS))
        self._squeeze_left = 0.0
        self._slip_ref = None
        self.events: list[tuple[float, str]] = []

    def observe(self, seen: Seen) -> None:
        """Queue a page state; it reaches the operator delay_s later."""
        self._pending.append(seen)

    def __call__(self, t: float) -> np.ndarray:
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t
        self._perceive(t)
        self._act(t, dt)
        return self.posture()

    def posture(self) -> np.ndarray:
        """The current posture [rad]: before closing starts, with hold_open, the open hand; else the movement
        at its phases (the thumb's and the fingers'), the joints that close during the movement (positive
        excursion: flexion, thumb opposition) scaled by their amplitude from the reference (amplitude_from:
        the first sample or the open hand); clipped to the human ranges."""
        if self._start_t is None and self.config.hold_open:
            return np.clip(POSTURES["open"], self.lower, self.upper)
        phase = np.where(THUMB, self.thumb_phase, self.finger_phase)
        grid = [self._thumb_phases if THUMB[j] else self._phases for j in range(self.movement.shape[1])]
        at = np.array([np.interp(phase[j], grid[j], self.movement[:, j]) for j in range(self.movement.shape[1])])
        fingers = self._finger_gain() if self.config.close_each_finger else self.amplitude
        gain = np.where(self._closing, np.where(THUMB, self.thumb_amplitude, fingers), 1.0)
        return np.clip(self._reference + gain * (at - self._reference), self.lower, self.upper)

    def _perceive(self, t: float) -> None:
        while self._pending and self._pending[0].t <= t - self.config.delay_s + 1e-9:
            self._seen = self._pending.pop(0)

    def _act(self, t: float, dt: float) -> None:
        c, seen = self.config, self._seen
        if seen is None:
            return
        if self._start_t is None:
            if ARM_PHASES.index(seen.arm_phase) < ARM_PHASES.index(c.start_phase):
                return
            self._start_t = t
            self.events.append((t, "start closing"))
        self._play(seen, dt)
        if not seen.grasp:
            self._slip_ref = None
            self._close_further(seen, dt)
            return
        if self._slip_ref is None:
            self._slip_ref = np.asarray(seen.p_HO, dtype=float)
            self._squeeze_left = c.squeeze
            self.events.append((t, "grasp seen: squeeze"))
        elif seen.arm_phase == "rise" and np.linalg.norm(np.asarray(seen.p_HO) - self._slip_ref) > c.slip_m:
            self._slip_ref = np.asarray(seen.p_HO, dtype=float)
            self._squeeze_left += c.slip_squeeze
            self.events.append((t, "slip seen: squeeze harder"))
        step = min(self._squeeze_left, c.squeeze / c.squeeze_s * dt)
        self._squeeze_left -= step
        self._grow(step, step)
        self._close_each_finger(seen, dt)

    def _play(self, seen: Seen, dt: float) -> None:
        """Rule 2: play each part of the movement to its end, whether or not a grasp is seen: the thumb's part
        over thumb_s (or grasp_s), then, with thumb_first, the fingers' part over grasp_s from the moment the
        thumb is seen touching or can close no further (once begun, the fingers' part plays on)."""
        c = self.config
        if self.thumb_phase < 1.0:
            self.thumb_phase = min(1.0, self.thumb_phase + dt / (c.thumb_s or c.grasp_s))
            if c.thumb_first:
                return
        if not self._fingers_go:
            self._fingers_go = not c.thumb_first or seen.thumb or self.thumb_amplitude >= c.max_amplitude
        if self._fingers_go and self.finger_phase < 1.0:
            self.finger_phase = min(1.0, self.finger_phase + dt / c.grasp_s)

    @property
    def finger_amplitudes(self) -> np.ndarray:
        """The amplitude of each finger (FINGERS order): the fingers' amplitude plus what it closed on its own."""
        grown = np.minimum(self.config.max_amplitude, self.amplitude + self.finger_extra)
        return np.where(self.finger_extra > 0, grown, self.amplitude)

    def _finger_gain(self) -> np.ndarray:
        """Per human joint, its finger's amplitude (the thumb's joints get a placeholder: THUMB selects)."""
        return np.where(FINGER_OF_JOINT >= 0, self.finger_amplitudes[FINGER_OF_JOINT], self.amplitude)

    def _close_further(self, seen: Seen, dt: float) -> None:
        """Rule 3: once a part has played out, close further the thumb or the fingers while not seen touching."""
        rate = self.config.close_rate * dt
        thumb = rate if self.thumb_phase >= 1.0 and not seen.thumb else 0.0
        together = not self.config.close_each_finger and self.finger_phase >= 1.0 and not seen.finger
        self._grow(rate if together else 0.0, thumb)
        self._close_each_finger(seen, dt)

    def _close_each_finger(self, seen: Seen, dt: float) -> None:
        """Rule 3 with close_each_finger: once the fingers' part has played out, each finger not seen touching
        closes further, also while a grasp is seen (the others wrap the object too)."""
        if not self.config.close_each_finger or self.finger_phase < 1.0:
            return
        untouched = np.array([d not in seen.digits for d in DIGIT_OF_FINGER])
        grown = np.minimum(self.config.max_amplitude - self.amplitude, self.finger_extra + self.config.close_rate * dt)
        self.finger_extra = np.where(untouched, np.maximum(self.finger_extra, grown), self.finger_extra)

    def _grow(self, fingers: float, thumb: float) -> None:
        self.amplitude = min(self.config.max_amplitude, self.amplitude + fingers)
        self.thumb_amplitude = min(self.config.max_amplitude, self.thumb_amplitude + thumb)


def _even_phases(path: np.ndarray) -> np.ndarray:
    """Phase [0, 1] of each sample of an (n, k) path [rad] when it is played at an even speed: its share of
    the path's length (all samples equally spaced if the path does not move)."""
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    if steps.sum() <= 0:
        return np.linspace(0.0, 1.0, path.shape[0])
    return np.concatenate([[0.0], np.cumsum(steps) / steps.sum()])
