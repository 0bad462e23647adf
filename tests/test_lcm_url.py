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
    first, last = (int(v) for v in open("/proc/sys/net/ipv4/ip_local_port_range").read().split())
    if first >= lcm_url.PRIVATE_LOW + 1000:
        assert (low, high) == (lcm_url.PRIVATE_LOW, first)
    else:
        assert low > last or (low, high) == (lcm_url.PRIVATE_LOW, 32768)
    ports = {_port(lcm_url.private_lcm_url(f"key-{i}")) for i in range(20)}
    assert len(ports) >= 15 and all(low <= p < high for p in ports)


@pytest.mark.parametrize(
    ("ephemeral", "expected"),
    [("32768\t60999\n", (20000, 32768)), ("10000 40000", (40001, 65536)), ("1024 65535", (20000, 32768))],
)
def test_the_private_range_avoids_the_ephemeral_one_or_falls_back(tmp_path, monkeypatch, ephemeral, expected):
    path = tmp_path / "ip_local_port_range"
    path.write_text(ephemeral)
    monkeypatch.setattr(lcm_url, "_EPHEMERAL_RANGE", path)
    assert lcm_url._private_range() == expected
    assert expected[0] <= _port(lcm_url.private_lcm_url("k")) < expected[1]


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
