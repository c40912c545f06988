"""Checking and opening an LCM URL with a clear error instead of a silent dead bus, and saying who else can reach it.

`DrakeLcm(url)` never raises: a malformed URL or a socket that cannot join its multicast group
prints a few lines from the LCM C library and gives an object that delivers nothing between
processes (it still hands its own publications to its own subscribers, so a self-test on one object
proves nothing). `open_lcm` checks the URL's form first, then sends one message from a second
`DrakeLcm` on the same URL and raises `LcmUrlError` (a ValueError, so the CLI prints it as a
message) if it does not arrive.

Exposure (`warn_if_exposed`): LCM's udpm provider joins the multicast group with INADDR_ANY, so
the kernel joins it on the interface of the route for the group address (usually the default
route's, e.g. eth0), and every host on that network can then send to the bus: `ttl=0` only keeps
what this machine *sends* on this machine. On Linux, /proc/net/igmp lists the interfaces the group
is joined on in this network namespace (by any program: one joined on eth0 by any socket lets the
group's packets in for every socket bound to it, IP_MULTICAST_ALL being Linux's default).
"""

from __future__ import annotations

import ipaddress
import os
import sys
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
        raise LcmUrlError(f"LCM URL {url!r}: no multicast address (e.g. udpm://239.255.76.67:7670?ttl=0)")
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise LcmUrlError(f"LCM URL {url!r}: {host!r} is not an IPv4 address") from None
    if address.version != 4 or not address.is_multicast:
        raise LcmUrlError(f"LCM URL {url!r}: {host} is not an IPv4 multicast address (224.0.0.0/4); "
                          f"LCM's udpm provider needs one, e.g. 239.255.76.67")
    if port is None or not 0 < port < 65536:
        raise LcmUrlError(f"LCM URL {url!r}: give a port, e.g. udpm://{host}:7670?ttl=0")
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key not in KNOWN_OPTIONS:
            raise LcmUrlError(f"LCM URL {url!r}: unknown option {key!r} (known: {', '.join(sorted(KNOWN_OPTIONS))})")
        if not value.isdigit():
            raise LcmUrlError(f"LCM URL {url!r}: option {key}={value!r} is not a non-negative integer")


def open_lcm(url: str, *, self_test_timeout: float = 1.0) -> DrakeLcm:
    """A DrakeLcm on `url` that is known to deliver (a message from a second DrakeLcm on it arrived)."""
    check_url(url)
    lcm = DrakeLcm(url)
    if url.startswith("memq"):
        return lcm
    sender = DrakeLcm(url)  # its own socket: what it sends reaches `lcm` only through the group
    channel = f"LCDP_SELF_TEST_{os.getpid()}_{time.monotonic_ns()}"
    got: list[bytes] = []
    lcm.Subscribe(channel, got.append)
    deadline = time.monotonic() + self_test_timeout
    sent = 0
    while not got and time.monotonic() < deadline:
        sender.Publish(channel, b"lcdp")
        sent += 1
        lcm.HandleSubscriptions(50)
    if not got:
        raise LcmUrlError(
            f"LCM URL {url!r} cannot be used: a test message sent on it did not come back within "
            f"{self_test_timeout:.1f} s ({sent} tries). The socket could not join the multicast group or "
            f"multicast does not loop back on this machine. Check the address and port; on a machine "
            f"with no multicast route add one (Linux: `sudo ip route add {urlsplit(url).hostname}/32 dev lo` "
            f"for this machine only, or the robot network's interface instead of lo).")
    return lcm


# ---- who else can reach the bus ---------------------------------------------------------------
def joined_interfaces(group: str, igmp: str | None = None) -> list[str] | None:
    """The network interfaces `group` (IPv4 multicast) is joined on in this network namespace, from
    /proc/net/igmp (or the text `igmp`); None where that is unknown (not Linux, or unreadable)."""
    if igmp is None:
        try:
            with open("/proc/net/igmp") as f:
                igmp = f.read()
        except OSError:
            return None
    # Groups are printed as the 32-bit address in the kernel's (host) byte order, in hex.
    key = f"{int.from_bytes(ipaddress.ip_address(group).packed, sys.byteorder):08X}"
    device, found = None, []
    for line in igmp.splitlines()[1:]:
        fields = line.split()
        if not fields:
            continue
        if not line[:1].isspace() and ":" in line:
            device = line.split(":", 1)[0].split()[-1]  # "1\tlo        :     2      V3"
        elif fields[0].upper() == key and device is not None and device not in found:
            found.append(device)
    return found


def exposure_warning(url: str, interfaces: list[str] | None) -> str | None:
    """The one-line warning for an LCM bus on `url` whose group is joined on `interfaces` (as
    `joined_interfaces` gives them; None: unknown), or None when only loopback can reach it."""
    parts = urlsplit(url)
    if parts.scheme != "udpm":
        return None  # memq://: in-process, nothing on any network
    group = parts.hostname
    ttl = dict(parse_qsl(parts.query)).get("ttl", "0")
    recipe = f"sudo ip route add {group}/32 dev lo (README, Safety: LCM)"
    if interfaces is None:
        return (f"warning: cannot tell which network interface LCM joined {group} on (no /proc/net/igmp); "
                f"unless it is loopback, any host on that network can send unauthenticated IIWA/WSG "
                f"status and commands to this bus; to keep it on this machine: {recipe}")
    outside = [name for name in interfaces if name != "lo"]
    if not outside:
        return None
    where = ", ".join(outside)
    if ttl == "0":
        return (f"warning: LCM group {group} is joined on {where}, not only loopback: ttl=0 keeps what this "
                f"machine sends here, but any host on that network can send unauthenticated IIWA/WSG status "
                f"and commands to this bus; to keep it on this machine: {recipe}")
    return (f"warning: LCM group {group} is joined on {where} and sends with ttl={ttl}: every host on that "
            f"network can send to and hear this bus; use it only on the robot cell's own network")


def warn_if_exposed(url: str, who: str, log=None) -> str | None:
    """Print (on stderr, prefixed by `who`) the exposure warning of the bus just opened on `url`, if any."""
    parts = urlsplit(url)
    if parts.scheme != "udpm":
        return None
    line = exposure_warning(url, joined_interfaces(parts.hostname))
    if line is not None:
        (log or (lambda text: print(text, file=sys.stderr, flush=True)))(f"{who}: {line}")
    return line
