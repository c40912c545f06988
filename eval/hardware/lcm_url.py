"""Checking and opening an LCM URL with a clear error instead of a silent dead bus.

`DrakeLcm(url)` never raises: a malformed URL or a socket that cannot join its multicast group
prints one line from the LCM C library and gives an object that silently sends and receives
nothing. `open_lcm` checks the URL's form first, then sends itself one message through the bus
and raises `LcmUrlError` (a ValueError, so the CLI prints it as a message) if it does not come back.
"""

from __future__ import annotations

import ipaddress
import os
import time
from urllib.parse import parse_qsl, urlsplit

from pydrake.lcm import DrakeLcm

KNOWN_OPTIONS = {"ttl", "recv_buf_size"}


class LcmUrlError(ValueError):
    """An LCM URL that is malformed or cannot be used on this machine."""


def check_url(url: str) -> None:
    """Raise LcmUrlError when `url` is not a usable udpm:// (or in-process memq://) LCM URL."""
    parts = urlsplit(url)
    if parts.scheme == "memq":
        return  # in-process bus (tests, one-process use): nothing to open
    if parts.scheme != "udpm":
        raise LcmUrlError(f"LCM URL {url!r}: expected udpm://ADDRESS:PORT?ttl=N (or memq:// for one "
                          f"process), not scheme {parts.scheme or '(none)'!r}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        raise LcmUrlError(f"LCM URL {url!r}: the port is not a number in 1..65535") from None
    if not host:
        raise LcmUrlError(f"LCM URL {url!r}: no multicast address (e.g. udpm://239.255.76.67:7667?ttl=0)")
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise LcmUrlError(f"LCM URL {url!r}: {host!r} is not an IPv4 address") from None
    if address.version != 4 or not address.is_multicast:
        raise LcmUrlError(f"LCM URL {url!r}: {host} is not an IPv4 multicast address (224.0.0.0/4); "
                          f"LCM's udpm provider needs one, e.g. 239.255.76.67")
    if port is None or not 0 < port < 65536:
        raise LcmUrlError(f"LCM URL {url!r}: give a port, e.g. udpm://{host}:7667?ttl=0")
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key not in KNOWN_OPTIONS:
            raise LcmUrlError(f"LCM URL {url!r}: unknown option {key!r} (known: {', '.join(sorted(KNOWN_OPTIONS))})")
        if not value.isdigit():
            raise LcmUrlError(f"LCM URL {url!r}: option {key}={value!r} is not a non-negative integer")


def open_lcm(url: str, *, self_test_timeout: float = 1.0) -> DrakeLcm:
    """A DrakeLcm on `url` that is known to deliver (a message sent to itself came back)."""
    check_url(url)
    lcm = DrakeLcm(url)
    if url.startswith("memq"):
        return lcm
    channel = f"LCDP_SELF_TEST_{os.getpid()}_{time.monotonic_ns()}"
    got: list[bytes] = []
    lcm.Subscribe(channel, got.append)
    deadline = time.monotonic() + self_test_timeout
    sent = 0
    while not got and time.monotonic() < deadline:
        lcm.Publish(channel, b"lcdp")
        sent += 1
        lcm.HandleSubscriptions(50)
    if not got:
        raise LcmUrlError(
            f"LCM URL {url!r} cannot be used: a test message sent on it did not come back within "
            f"{self_test_timeout:.1f} s ({sent} tries). The socket could not join the multicast group or "
            f"multicast does not loop back on this machine. Check the address and port; on a machine "
            f"with no multicast route add one (Linux: `sudo ip route add 224.0.0.0/4 dev lo` for "
            f"loopback only, or the robot network's interface instead of lo).")
    return lcm
