"""The bus's URLs, defined once: the default host-local one, and private ones for runs of their own.

Every URL is UDP multicast with ttl=0, so nothing leaves this machine. A
private URL (tests, the bench, the demo, replays, the experiment's camera
trials) needs a port that no other socket holds, because a socket bound
without SO_REUSEADDR makes LCM's bind fail ("bind: Address already in use").
Ports are therefore taken below the kernel's ephemeral range (where
short-lived client sockets, a browser's for example, are given theirs) and
probed before use. The probe and LCM's own bind are two steps: two runs
that draw the same port in that gap could still share it; the key spreads
their starting points over the range to make that unlikely.
"""

import socket
import zlib
from pathlib import Path

MULTICAST_GROUP = "239.255.76.67"
DEFAULT_PORT = 7667
# Private ports are drawn from [PRIVATE_LOW, the ephemeral range's start) (Linux default start: 32768).
PRIVATE_LOW = 20000
_EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")
_PROBES = 64


def host_local_url(port: int) -> str:
    """The multicast URL on `port` that stays on this host (ttl=0)."""
    if not 0 < port < 65536:
        raise ValueError(f"LCM port {port} is not in 1..65535")
    return f"udpm://{MULTICAST_GROUP}:{port}?ttl=0"


DEFAULT_LCM_URL = host_local_url(DEFAULT_PORT)


def private_lcm_url(key: str) -> str:
    """A host-local URL on a port no socket holds now; `key` (a test id, a pid) picks where the search starts.

    Different keys start at different ports, so concurrent runs do not share a
    bus; the probe skips ports that are taken. Raises OSError if no port in
    the first _PROBES candidates is free.
    """
    low, high = _private_range()
    start = zlib.crc32(key.encode()) % (high - low)
    for i in range(_PROBES):
        port = low + (start + i) % (high - low)
        if _udp_port_free(port):
            return host_local_url(port)
    raise OSError(
        f"no free UDP port for a private LCM bus in {_PROBES} tries from {low + start} (range {low}..{high - 1})"
    )


def _private_range() -> tuple[int, int]:
    """[low, high) of private ports: below the ephemeral range, else above it; if neither side has
    1000 ports (a tuned range such as 1024-65535), [PRIVATE_LOW, 32768), left to the probe."""
    try:
        first, last = (int(v) for v in _EPHEMERAL_RANGE.read_text().split())
    except (OSError, ValueError):
        first, last = 32768, 60999
    if first - PRIVATE_LOW >= 1000:
        return PRIVATE_LOW, first
    if 65536 - (last + 1) >= 1000:
        return last + 1, 65536
    return PRIVATE_LOW, 32768


def _udp_port_free(port: int) -> bool:
    """True if a UDP socket can bind `port` without SO_REUSEADDR (so no socket, LCM's included, holds it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("", port))
        except OSError:
            return False
    return True
