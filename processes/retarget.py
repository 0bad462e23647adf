"""Retargeting/synergy service: HAND_LANDMARKS -> ALLEGRO_COMMAND through k synergies.

Channels in: HAND_LANDMARKS (hand_landmarks_t), TELEOP_MODE (teleop_mode_t).
Channels out: ALLEGRO_COMMAND (drake lcmt_allegro_command, 16 targets in
joint_0..joint_15 order [rad], one per landmarks message), HAND_ANGLES
(hand_angles_t), SYNERGY_STATE (synergy_state_t), TELEOP_MODE_APPLIED
(teleop_mode_t with every field set: the mode in use, after every TELEOP_MODE
and once a second; processes/teleop_mode.py), SYNTELEOP_STATUS (heartbeat with
counters).

The command's utime is the utime of the landmarks message it answers, so a
replayed landmarks log gives the same command stream, and the simulation can
measure the latency from the landmarks' publication. `--summary FILE` writes,
at exit, the counters and the service's share of that latency [ms]: landmarks
publish -> receipt here (`landmarks_receipt_ms`, the bus hop from the tracker)
and landmarks publish -> command published (`landmarks_to_command_ms`, that
hop plus decoding, the core's step and encoding). Only the newest landmarks
message is processed when several are waiting: older ones are stale, dropped
and counted (`landmarks_dropped_stale`). Everything else is
synteleop.retarget_core.RetargetCore.
"""

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np
from drake import lcmt_allegro_command

from synteleop import hand_kernel
from synteleop.allegro_map import NUM_ALLEGRO_JOINTS, allegro_limits_from_model
from synteleop.config import load_config
from synteleop.joints import HUMAN_JOINT_NAMES, NUM_HUMAN_JOINTS
from synteleop.retarget_core import LandmarksSample, RetargetConfig, RetargetCore, RetargetFiles, StepOutput
from synteleop.synergies import PROJECTION_MODES, SynergyBasis, default_basis
from synteleop_lcm import hand_angles_t, hand_landmarks_t, synergy_state_t, teleop_mode_t

from .runtime import (
    ProcessRuntime,
    add_common_arguments,
    add_latency_sample,
    channels_of,
    latency_stats,
    now_utime,
    setup_logging,
)
from .teleop_mode import applied_message

HANDEDNESS = {hand_landmarks_t.RIGHT: "right", hand_landmarks_t.LEFT: "left"}
# Latency samples kept per figure (about 1.8 h at 30 fps); later ones are not recorded.
MAX_LATENCY_SAMPLES = 200_000
log = logging.getLogger("synteleop.retarget")


def sample_from_message(msg: hand_landmarks_t) -> LandmarksSample | None:
    """The service's view of a landmarks message, or None when its arrays have the wrong size."""
    world = np.asarray(msg.world_landmarks, dtype=float)
    image = np.asarray(msg.image_landmarks, dtype=float)
    if world.shape != (21, 3) or image.shape != (21, 3):
        return None
    return LandmarksSample(
        t=msg.capture_utime * 1e-6,
        tracking=msg.tracking_state == hand_landmarks_t.TRACKING,
        world=world,
        image=image,
        width=int(msg.image_width),
        height=int(msg.image_height),
        handedness=HANDEDNESS.get(msg.handedness, ""),
    )


def command_message(utime: int, positions: np.ndarray) -> lcmt_allegro_command:
    msg = lcmt_allegro_command()
    msg.utime = int(utime)
    msg.num_joints = NUM_ALLEGRO_JOINTS
    msg.joint_position = [float(v) for v in positions]
    msg.num_torques = 0
    msg.joint_torque = []
    return msg


def angles_message(utime: int, landmarks_utime: int, angles: np.ndarray | None) -> hand_angles_t:
    msg = hand_angles_t()
    msg.utime, msg.landmarks_utime = int(utime), int(landmarks_utime)
    valid = angles is not None
    msg.angles = [float(v) for v in angles] if valid else [0.0] * NUM_HUMAN_JOINTS
    msg.valid = [valid] * NUM_HUMAN_JOINTS
    msg.joint_names = list(HUMAN_JOINT_NAMES)
    return msg


def synergy_message(utime: int, landmarks_utime: int, core: RetargetCore, out: StepOutput) -> synergy_state_t:
    msg = synergy_state_t()
    msg.utime, msg.landmarks_utime = int(utime), int(landmarks_utime)
    msg.k = core.projector.k
    msg.projection = synergy_state_t.CENTRED if core.projector.mode == "centred" else synergy_state_t.LINEAR
    coeffs = [] if out.coefficients is None else [float(c) for c in out.coefficients]
    msg.num_coefficients = len(coeffs)
    msg.coefficients = coeffs
    msg.residual = float(out.residual) if np.isfinite(out.residual) else 0.0
    msg.basis_id = core.basis_id
    return msg


class RetargetProcess:
    """Moves messages in and out of a RetargetCore."""

    def __init__(
        self,
        rt: ProcessRuntime,
        core: RetargetCore,
        *,
        publish_extras: bool = True,
        announce_period: float | None = None,
    ):
        """announce_period: publish TELEOP_MODE_APPLIED after every TELEOP_MODE and every this many
        seconds [s]; None (replays, tests) never."""
        self.rt, self.core, self.publish_extras = rt, core, publish_extras
        self.announce_period = announce_period
        self._next_announce = 0.0
        self._pending: hand_landmarks_t | None = None
        # Landmarks publish -> receipt here, and -> command published [ms] (wall clock; see the module doc).
        self.receipt_ms: list[float] = []
        self.to_command_ms: list[float] = []
        rt.lcm.subscribe(rt.channels.hand_landmarks, self._on_landmarks)
        rt.lcm.subscribe(rt.channels.teleop_mode, self._on_mode)

    def _on_landmarks(self, channel: str, data: bytes) -> None:
        received = now_utime()
        msg = self.rt.decode(hand_landmarks_t, data, channel)
        if msg is None:
            return
        add_latency_sample(self.receipt_ms, received, msg.utime, MAX_LATENCY_SAMPLES)
        if self._pending is not None:
            self.rt.count("landmarks_dropped_stale")
        self._pending = msg

    def _on_mode(self, channel: str, data: bytes) -> None:
        msg = self.rt.decode(teleop_mode_t, data, channel)
        if msg is None:
            return
        try:
            apply_mode(self.core, msg)
            self.rt.count("mode_changes")
            log.info("mode: k=%d %s, %s, map %s (%s), paused=%s", self.core.projector.k, self.core.projector.mode,
                     self.core.config.retargeter, self.core.map_variant, self.core.map_file_in_use or "published",
                     self.core.paused)  # fmt: skip
        except Exception as exc:  # noqa: BLE001 - a bad mode request never stops the service
            self.rt.count("mode_rejected", warn=f"{channel} rejected: {type(exc).__name__}: {exc}")
        self.announce(force=True)

    def announce(self, force: bool = False) -> None:
        """Publish the mode in use on the teleop_mode_applied channel (now with force, else once a period)."""
        if self.announce_period is None:
            return
        t = time.monotonic()
        if not force and t < self._next_announce:
            return
        self._next_announce = t + self.announce_period
        self.rt.lcm.publish(self.rt.channels.teleop_mode_applied, applied_message(self.core, now_utime()).encode())

    def process_pending(self) -> StepOutput | None:
        msg, self._pending = self._pending, None
        if msg is None:
            return None
        sample = sample_from_message(msg)
        if sample is None:
            self.rt.count("landmarks_rejected_size", warn=f"{self.rt.channels.hand_landmarks} with wrong array sizes")
            return None
        out = self.core.step(sample)
        if sample.tracking and out.angles is None and out.state != "paused":
            self.rt.count("landmarks_rejected_invalid", warn="unusable landmarks (NaN/inf or degenerate hand)")
        self.rt.count(f"state_{out.state}")
        self.rt.state = out.state
        channels = self.rt.channels
        self.rt.lcm.publish(channels.allegro_command, command_message(msg.utime, out.command).encode())
        add_latency_sample(self.to_command_ms, now_utime(), msg.utime, MAX_LATENCY_SAMPLES)
        self.rt.count("commands")
        if self.publish_extras:
            stamp = now_utime()
            self.rt.lcm.publish(channels.hand_angles, angles_message(stamp, msg.utime, out.angles).encode())
            self.rt.lcm.publish(channels.synergy_state, synergy_message(stamp, msg.utime, self.core, out).encode())
        return out

    def summary(self) -> dict:
        """The --summary JSON: counters and the latencies {median, p99, max, count} [ms]."""
        return {
            "counters": dict(sorted(self.rt.counters.items())),
            "landmarks_receipt_ms": latency_stats(self.receipt_ms),
            "landmarks_to_command_ms": latency_stats(self.to_command_ms),
        }

    def spin(self) -> None:
        while self.rt.running:
            self.rt.drain(0.05)
            self.process_pending()
            self.announce()
            self.rt.heartbeat()


def apply_mode(core: RetargetCore, msg: teleop_mode_t) -> None:
    """Apply a TELEOP_MODE message (fields at their UNCHANGED value are left alone), all of it or, when any
    field is invalid (ValueError), none of it (RetargetCore.atomically)."""
    with core.atomically():
        k = core.projector.k if msg.k == teleop_mode_t.UNCHANGED else int(msg.k)
        if msg.projection == teleop_mode_t.UNCHANGED:
            mode = core.projector.mode
        elif msg.projection in (teleop_mode_t.LINEAR, teleop_mode_t.CENTRED):
            mode = PROJECTION_MODES[msg.projection]
        else:
            raise ValueError(f"unknown projection {msg.projection}")
        if msg.pause not in (0, 1, teleop_mode_t.UNCHANGED):
            raise ValueError(f"pause must be 0, 1 or -1, got {msg.pause}")
        if msg.retargeter:
            core.set_retargeter(msg.retargeter)
        if msg.map_variant:
            core.set_map(None if msg.map_variant == "published" else msg.map_variant)
        core.set_projection(k, mode)
        if msg.pause in (0, 1):
            core.paused = bool(msg.pause)


def build_core(config: RetargetConfig) -> RetargetCore:
    basis = SynergyBasis.load(config.basis_file) if config.basis_file else default_basis()
    limits = allegro_limits_from_model(config.drake_models or None)
    # Every file a mode change can ask for is read now, so a TELEOP_MODE reads none (retarget_core.RetargetFiles),
    # and the compiled hand math is loaded now (~0.5 s), not when the first landmarks arrive.
    hand_kernel.warm_up()
    return RetargetCore(config, basis, limits, RetargetFiles(config).preload())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--k", type=int, help="synergies (0 = all DOF); overrides the config")
    parser.add_argument("--projection", choices=PROJECTION_MODES, help="overrides the config")
    parser.add_argument(
        "--retargeter",
        choices=["direct", "vector", "dexpilot"],
        help="overrides the config (a mode request changes it live)",
    )
    parser.add_argument("--summary", help="write a JSON summary (counters, latency) here at exit")
    add_common_arguments(parser)


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    config = load_config(RetargetConfig, args.config)
    if args.k is not None:
        config.k = args.k
    if args.projection is not None:
        config.projection = args.projection
    if args.retargeter is not None:
        config.retargeter = args.retargeter
    core = build_core(config)
    rt = ProcessRuntime("retarget", args.lcm_url, channels=channels_of(args), duration=args.duration)
    rt.state = "waiting"
    process = RetargetProcess(rt, core, announce_period=1.0)
    log.info("retarget: %s, k=%d (%s), map %s, basis %s, listening on %s", config.retargeter, config.k,
             config.projection, core.map_file_in_use or "published", core.basis_id, rt.channels.hand_landmarks)  # fmt: skip
    try:
        process.spin()
    finally:
        rt.state = "stopped"
        rt.heartbeat(force=True)
        if args.summary:
            Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
            Path(args.summary).write_text(json.dumps(process.summary(), indent=1) + "\n")
    return 0
