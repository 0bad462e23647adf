"""The LCM channels of the pipeline: every channel's name and message type, defined once.

`Channels` holds the name of each channel, with the default names as field
defaults; `MESSAGE_TYPES` the LCM type each one carries. Every process, tool
and the in-process co-simulation take their names from a `Channels`, never
from literals (tests/test_channels.py scans the sources for them). To rename
channels for every process at once, write a YAML file of `Channels` fields,
e.g. `allegro_command: MY_ALLEGRO_COMMAND`, and give it to every process with
`--channels FILE` or the environment variable SYNTELEOP_CHANNELS (inherited by
every process `synteleop up` starts). Pure: no LCM import.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the field types at run time.

import dataclasses as dc
import os
from pathlib import Path

# The environment variable naming the channels YAML file of every process (the default of --channels).
ENV_VAR = "SYNTELEOP_CHANNELS"


@dc.dataclass
class Channels:
    """The name of every channel on the bus (see the README's "Channels" for who sends what)."""

    hand_landmarks: str = "HAND_LANDMARKS"
    hand_pose: str = "HAND_POSE"
    teleop_mode: str = "TELEOP_MODE"
    teleop_mode_applied: str = "TELEOP_MODE_APPLIED"
    hand_angles: str = "HAND_ANGLES"
    synergy_state: str = "SYNERGY_STATE"
    iiwa_command: str = "IIWA_COMMAND"
    allegro_command: str = "ALLEGRO_COMMAND"
    iiwa_status: str = "IIWA_STATUS"
    allegro_status: str = "ALLEGRO_STATUS"
    object_state: str = "OBJECT_STATE"
    contact_summary: str = "CONTACT_SUMMARY"
    process_status: str = "SYNTELEOP_STATUS"

    def validate(self) -> None:
        """Raise ValueError for an empty name or two channels of one name."""
        names = self.names()
        empty = [field for field, name in names.items() if not name.strip()]
        if empty:
            raise ValueError(f"empty channel name for {empty}")
        fields_of: dict[str, list[str]] = {}
        for field, name in names.items():
            fields_of.setdefault(name, []).append(field)
        shared = {name: fields for name, fields in fields_of.items() if len(fields) > 1}
        if shared:
            raise ValueError(f"one name for several channels: {shared}")

    def names(self) -> dict[str, str]:
        """Field -> channel name, in field order."""
        return dc.asdict(self)

    def types(self) -> dict[str, str]:
        """Channel name -> its message type `package.type`."""
        return {name: MESSAGE_TYPES[field] for field, name in self.names().items()}


# The message type on each channel (`package.type`): ours in synteleop_lcm, Drake's in drake.
# lcmt_iiwa_command and lcmt_allegro_command share one fingerprint; where a fingerprint alone decides
# (a channel of no known name), the first type here wins: lcmt_iiwa_command.
MESSAGE_TYPES = {
    "hand_landmarks": "synteleop_lcm.hand_landmarks_t",
    "hand_pose": "synteleop_lcm.hand_pose_t",
    "teleop_mode": "synteleop_lcm.teleop_mode_t",
    "teleop_mode_applied": "synteleop_lcm.teleop_mode_t",
    "hand_angles": "synteleop_lcm.hand_angles_t",
    "synergy_state": "synteleop_lcm.synergy_state_t",
    "iiwa_command": "drake.lcmt_iiwa_command",
    "allegro_command": "drake.lcmt_allegro_command",
    "iiwa_status": "drake.lcmt_iiwa_status",
    "allegro_status": "drake.lcmt_allegro_status",
    "object_state": "synteleop_lcm.object_state_t",
    "contact_summary": "synteleop_lcm.contact_summary_t",
    "process_status": "synteleop_lcm.process_status_t",
}


def default_channels_file() -> str | None:
    """The channels file named by SYNTELEOP_CHANNELS, or None (the default names)."""
    return os.environ.get(ENV_VAR) or None


def load_channels(path: str | Path | None = None) -> Channels:
    """Channels from a YAML file of Channels fields, loaded strictly (synteleop.config.load_config); None -> defaults."""
    from synteleop.config import load_config

    return load_config(Channels, path)


def message_utime(data: bytes) -> int | None:
    """The utime [us] of an encoded message of any of MESSAGE_TYPES (each starts with an 8-byte
    fingerprint, then utime as a big-endian int64), without decoding it; None if too short."""
    return int.from_bytes(data[8:16], "big", signed=True) if len(data) >= 16 else None
