"""`synteleop mode`: switch the retargeting service's mode from a terminal, and show what it applied.

    synteleop mode --k 2                       # 2 synergies; everything else unchanged
    synteleop mode --projection centred --retargeter vector
    synteleop mode --map calibrated            # published | calibrated | a map YAML
    synteleop mode --pause / --resume
    synteleop mode                             # change nothing: print the mode in use

One TELEOP_MODE request is published (the fields not given are UNCHANGED),
then the command waits up to --timeout seconds for the service's answer on
TELEOP_MODE_APPLIED and prints it, with the first SYNERGY_STATE that shows the
new k when frames are flowing. Exit status: 0 when the service applied the
request, 1 when no service answered or it did not apply a field (the service
logs why), 2 for a bad request (one line, and nothing is sent).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from synteleop.channels import Channels
from synteleop.processes.runtime import DEFAULT_LCM_URL, add_channels_argument, channels_of, now_utime
from synteleop.processes.teleop_mode import (
    MAP_VARIANTS,
    describe,
    differences,
    mode_request,
    projection_name,
)
from synteleop_lcm import synergy_state_t, teleop_mode_t


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--k", type=int, help="synergies: 0 = all DOF, 1..4")
    parser.add_argument("--projection", help="linear | centred")
    parser.add_argument("--retargeter", help="direct | vector | dexpilot")
    parser.add_argument("--map", dest="map_variant", help=f"{' | '.join(MAP_VARIANTS)} | a map YAML")
    pause = parser.add_mutually_exclusive_group()
    pause.add_argument("--pause", dest="pause", action="store_const", const=True, help="hold the last command")
    pause.add_argument("--resume", dest="pause", action="store_const", const=False, help="follow the hand again")
    parser.add_argument("--timeout", type=float, default=2.0, help="wait this long for the service's answer [s] (> 0)")
    parser.add_argument(
        "--lcm-url",
        default=os.environ.get("LCM_DEFAULT_URL", DEFAULT_LCM_URL),
        help="LCM provider URL (default: host-local multicast, ttl=0)",
    )
    add_channels_argument(parser)


def map_argument(value: str | None) -> str | None:
    """A named map, or a map YAML checked here (an existing file as an absolute path); ValueError if bad."""
    if value is None or value in MAP_VARIANTS:
        return value
    from synteleop.allegro_map import load_map_rules
    from synteleop.config import ConfigError

    try:
        load_map_rules(value)
    except (ConfigError, OSError, ValueError, TypeError) as exc:
        raise ValueError(f"--map {value}: not a named map ({', '.join(MAP_VARIANTS)}) nor a map YAML: {exc}") from None
    return str(Path(value).resolve()) if Path(value).is_file() else value


def build_request(args: argparse.Namespace) -> teleop_mode_t:
    """The TELEOP_MODE request of the arguments; ValueError for a bad one."""
    from synteleop.synergies import default_basis

    if not args.timeout > 0:
        raise ValueError(f"--timeout must be > 0 s, got {args.timeout}")
    return mode_request(k=args.k, projection=args.projection, retargeter=args.retargeter,
                        map_variant=map_argument(args.map_variant), pause=args.pause,
                        basis_size=default_basis().V.shape[1], utime=now_utime())  # fmt: skip


class Answers:
    """TELEOP_MODE_APPLIED and SYNERGY_STATE messages received after the request was sent."""

    def __init__(self, lc, channels: Channels):
        self.applied: list[teleop_mode_t] = []
        self.synergy: list[synergy_state_t] = []
        lc.subscribe(channels.teleop_mode_applied, lambda _c, data: self._keep(self.applied, teleop_mode_t, data))
        lc.subscribe(channels.synergy_state, lambda _c, data: self._keep(self.synergy, synergy_state_t, data))

    @staticmethod
    def _keep(into: list, message_type, data: bytes) -> None:
        try:
            into.append(message_type.decode(data))
        except Exception:  # noqa: BLE001 - someone else's bad message is not our answer
            pass


def wait_for_answer(lc, answers: Answers, request: teleop_mode_t, timeout_s: float):
    """(the applied mode that matches the request, or the last one seen, or None; a SYNERGY_STATE with the
    applied k, or None), waiting at most timeout_s [s]."""
    deadline = time.monotonic() + timeout_s
    match = frame = None
    while time.monotonic() < deadline:
        lc.handle_timeout(max(1, int(1000 * min(0.05, deadline - time.monotonic()))))
        match = match or next((a for a in answers.applied if not differences(request, a)), None)
        if match is not None:
            frame = next((s for s in answers.synergy if s.k == match.k and s.projection == match.projection), None)
            # Frames flow at 30 Hz when a tracker runs: wait a little for one, never for long.
            if frame is not None or not answers.synergy and time.monotonic() > deadline - timeout_s / 2:
                break
    return match or (answers.applied[-1] if answers.applied else None), frame


def report(
    request: teleop_mode_t, applied: teleop_mode_t | None, frame, url: str, timeout_s: float, channels: Channels
) -> int:
    if applied is None:
        print(f"synteleop mode: no retarget service answered on {channels.teleop_mode_applied} within {timeout_s:g} s "
              f"(is `synteleop retarget` running on {url}?)", file=sys.stderr)  # fmt: skip
        return 1
    print(f"applied: {describe(applied)}")
    if frame is not None:
        print(f"{channels.synergy_state}: k={frame.k} {projection_name(frame.projection)} (basis {frame.basis_id})")
    else:
        print(f"{channels.synergy_state}: none with that k yet (no frames: is a tracker running?)")
    missing = differences(request, applied)
    if missing:
        print(f"synteleop mode: the service did not apply {'; '.join(missing)} (its log says why)", file=sys.stderr)
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    import lcm

    try:
        request = build_request(args)
    except ValueError as exc:
        print(f"synteleop mode: {exc}", file=sys.stderr)
        return 2
    channels = channels_of(args)
    lc = lcm.LCM(args.lcm_url)
    answers = Answers(lc, channels)
    lc.publish(channels.teleop_mode, request.encode())
    applied, frame = wait_for_answer(lc, answers, request, args.timeout)
    return report(request, applied, frame, args.lcm_url, args.timeout, channels)
