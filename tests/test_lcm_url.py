"""The bus's URLs: host-local, and private ones on ports that nothing holds."""

import re
import socket

import lcm
import pytest

from synteleop import lcm_url


def _port(url: str) -> int:
    match = re.fullmatch(rf"udpm://{re.escape(lcm_url.MULTICAST_GROUP)}:(\d+)\?ttl=0", url)
    assert match, url
    return int(match.group(1))


def test_the_default_url_stays_on_this_host():
    assert lcm_url.DEFAULT_LCM_URL == "udpm://239.255.76.67:7667?ttl=0"
    with pytest.raises(ValueError, match="70000"):
        lcm_url.host_local_url(70000)


def test_private_ports_lie_below_the_ephemeral_range_and_differ_by_key():
    low, high = lcm_url._private_range()
    first = int(open("/proc/sys/net/ipv4/ip_local_port_range").read().split()[0])
    assert high <= first or low > first
    ports = {_port(lcm_url.private_lcm_url(f"key-{i}")) for i in range(20)}
    assert len(ports) >= 15 and all(low <= p < high for p in ports)


def test_a_port_held_by_another_socket_is_skipped_and_lcm_binds_the_one_given():
    """The failure CI saw: a socket without SO_REUSEADDR on the port made LCM's bind fail."""
    key = "held-port-test"
    port = _port(lcm_url.private_lcm_url(key))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind(("", port))
        url = lcm_url.private_lcm_url(key)
        assert _port(url) != port
        bus = lcm.LCM(url)
        assert bus.subscribe("ANY", lambda _c, _d: None) is not None
