"""Robust reading and deterministic writing of LCM log files (the format lcm-logger writes).

An LCM log is a sequence of events, each (all integers big-endian):
sync word 0xEDA1DA01 (uint32), event number (int64), timestamp [us] (int64),
channel length (int32), data length (int32), channel (UTF-8), data.
`lcm.EventLog` raises on a truncated tail and cannot skip a damaged event, so
this module reads the bytes itself:

- a truncated tail (an event cut short by a crash or a full disk) ends the
  log and is counted (`truncated_tail_bytes`), never raised;
- bytes that are not an event (a damaged header) are skipped up to the next
  sync word and counted (`skipped_bytes`);
- messages are decoded by their LCM fingerprint (the first 8 bytes of the
  data), as lcm-spy does, against the project's types and Drake's; a
  fingerprint that matches no known type is an unknown message
  (`unknown_channels`), one whose decode raises is a decode error
  (`decode_errors`). Both are counted per channel and skipped.

`write_log` writes events with event numbers 0, 1, 2, ... and the timestamps
given: the same events give the same bytes on every run and machine (no wall
clock, no host data), and lcm-logplayer / lcm.EventLog read the result.
"""

from __future__ import annotations

import dataclasses
import struct
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path

from synteleop.channels import MESSAGE_TYPES, Channels

SYNC = 0xEDA1DA01
_HEADER = struct.Struct(">IqqII")
_SYNC_BYTES = struct.pack(">I", SYNC)
# Sanity bounds on one event (a damaged header otherwise asks for gigabytes).
MAX_CHANNEL_LEN = 256
MAX_DATA_LEN = 256 * 1024 * 1024


@dataclasses.dataclass(frozen=True)
class Event:
    """One log event: timestamp [us] (the logger's receive time, or sim time), channel, encoded message."""

    timestamp: int
    channel: str
    data: bytes


@dataclasses.dataclass
class ReadReport:
    """What reading a log found besides its events."""

    events: int = 0
    truncated_tail_bytes: int = 0
    skipped_bytes: int = 0
    bad_channel_names: int = 0

    @property
    def clean(self) -> bool:
        return not (self.truncated_tail_bytes or self.skipped_bytes or self.bad_channel_names)

    def problems(self) -> list[str]:
        out = []
        if self.truncated_tail_bytes:
            out.append(f"truncated tail: {self.truncated_tail_bytes} bytes after the last whole event ignored")
        if self.skipped_bytes:
            out.append(f"damaged data: {self.skipped_bytes} bytes skipped to the next event")
        if self.bad_channel_names:
            out.append(f"{self.bad_channel_names} events with a channel name that is not UTF-8 skipped")
        return out


def iter_events(path: str | Path, report: ReadReport | None = None) -> Iterator[Event]:
    """Events of a log file in file order; problems go to `report` (never raised)."""
    report = ReadReport() if report is None else report
    buf = Path(path).read_bytes()
    pos, n = 0, len(buf)
    while pos < n:
        if n - pos < _HEADER.size:
            report.truncated_tail_bytes += n - pos
            return
        sync, _number, timestamp, channel_len, data_len = _HEADER.unpack_from(buf, pos)
        if sync != SYNC or channel_len > MAX_CHANNEL_LEN or data_len > MAX_DATA_LEN:
            nxt = buf.find(_SYNC_BYTES, pos + 1)
            if nxt < 0:
                # No further event: a damaged tail.
                report.skipped_bytes += n - pos
                return
            report.skipped_bytes += nxt - pos
            pos = nxt
            continue
        start = pos + _HEADER.size
        end = start + channel_len + data_len
        if end > n:
            report.truncated_tail_bytes += n - pos
            return
        try:
            channel = buf[start : start + channel_len].decode("utf-8")
        except UnicodeDecodeError:
            report.bad_channel_names += 1
            pos = end
            continue
        report.events += 1
        yield Event(int(timestamp), channel, bytes(buf[start + channel_len : end]))
        pos = end


def read_log(path: str | Path) -> tuple[list[Event], ReadReport]:
    """All events of a log and the read report."""
    report = ReadReport()
    events = list(iter_events(path, report))
    return events, report


def encode_events(events: Iterable[Event]) -> bytes:
    chunks = []
    for number, event in enumerate(events):
        channel = event.channel.encode("utf-8")
        chunks.append(_HEADER.pack(SYNC, number, int(event.timestamp), len(channel), len(event.data)))
        chunks.append(channel)
        chunks.append(event.data)
    return b"".join(chunks)


def write_log(path: str | Path, events: Iterable[Event]) -> Path:
    """Write events (in the order given) as an LCM log; same events -> same bytes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode_events(events))
    return path


# Decoding by fingerprint ---------------------------------------------------------------------


def message_classes() -> dict[str, type]:
    """Type name -> LCM Python class, for every type on the pipeline's channels (synteleop.channels)."""
    import importlib

    qualified = dict.fromkeys(MESSAGE_TYPES.values())  # in MESSAGE_TYPES' order: the first of a fingerprint wins
    classes = [getattr(importlib.import_module(package), name) for package, name in (q.split(".") for q in qualified)]
    return {cls.__name__: cls for cls in classes}


@dataclasses.dataclass
class DecodeStats:
    """Per-channel counts of what decoding skipped."""

    unknown: Counter = dataclasses.field(default_factory=Counter)  # channel -> events of no known type
    errors: Counter = dataclasses.field(default_factory=Counter)  # channel -> events whose decode raised
    wrong_type: Counter = dataclasses.field(default_factory=Counter)  # channel -> events of an unexpected type

    def total(self) -> int:
        return sum(self.unknown.values()) + sum(self.errors.values()) + sum(self.wrong_type.values())

    def problems(self) -> list[str]:
        out = []
        for what, counter in (("unknown type", self.unknown), ("decode error", self.errors),
                              ("unexpected type", self.wrong_type)):  # fmt: skip
            for channel, count in sorted(counter.items()):
                out.append(f"{channel}: {count} events skipped ({what})")
        return out


class Decoder:
    """Decode events by fingerprint, counting (never raising) what cannot be decoded."""

    def __init__(self, channels: Channels | None = None):
        """Decoding tries the type of each of `channels` first (synteleop.channels; default names when None):
        lcmt_iiwa_command and lcmt_allegro_command have the same fingerprint, so it alone cannot tell them apart.
        Other channels are decoded by fingerprint."""
        self.classes = message_classes()
        self.by_fingerprint: dict[bytes, type] = {}
        for cls in self.classes.values():
            self.by_fingerprint.setdefault(cls._get_packed_fingerprint(), cls)
        types = (channels or Channels()).types()
        self.by_channel = {channel: self.classes[name.split(".")[-1]] for channel, name in types.items()}
        self.stats = DecodeStats()

    def type_of(self, event: Event) -> type | None:
        """The channel's type when the fingerprint matches it, else the type of the fingerprint (None: unknown)."""
        fingerprint = bytes(event.data[:8])
        cls = self.by_channel.get(event.channel)
        if cls is not None and cls._get_packed_fingerprint() == fingerprint:
            return cls
        return self.by_fingerprint.get(fingerprint)

    def decode(self, event: Event, expected: type | None = None):
        """The decoded message, or None (counted) when unknown, undecodable or not of the channel's type."""
        cls = self.type_of(event)
        if cls is None:
            self.stats.unknown[event.channel] += 1
            return None
        expected = expected or self.by_channel.get(event.channel)
        if expected is not None and cls is not expected:
            self.stats.wrong_type[event.channel] += 1
            return None
        try:
            return cls.decode(event.data)
        except Exception:  # noqa: BLE001 - any failure of a generated decoder is a decode error
            self.stats.errors[event.channel] += 1
            return None


def channel_stream(events: Iterable[Event], decoder: Decoder, channel: str):
    """(event timestamps [us] as an int64 array, decoded messages) of one channel, in event order;
    messages the decoder cannot decode are counted by it and left out."""
    import numpy as np

    times, msgs = [], []
    for event in events:
        if event.channel == channel:
            msg = decoder.decode(event)
            if msg is not None:
                times.append(event.timestamp)
                msgs.append(msg)
    return np.array(times, dtype=np.int64), msgs
