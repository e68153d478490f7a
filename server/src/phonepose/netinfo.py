"""The addresses a phone on the same network can reach this machine at, and QR codes."""

from __future__ import annotations

import contextlib
import io
import ipaddress
import socket

import segno

# A documentation address (RFC 5737): connecting a UDP socket to it sends no packet, it only
# asks the kernel which local address the default route would use.
_PROBE = ("192.0.2.1", 9)


def lan_addresses() -> list[str]:
    """IPv4 addresses of this machine other than loopback, the default route's first."""
    found: list[str] = []
    with contextlib.suppress(OSError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.connect(_PROBE)
        found.append(probe.getsockname()[0])
    with contextlib.suppress(OSError):
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            found.append(str(info[4][0]))
    out: list[str] = []
    for address in found:
        ip = ipaddress.ip_address(address)
        if not (ip.is_loopback or ip.is_unspecified or ip.is_link_local) and address not in out:
            out.append(address)
    return out


def terminal_qr(text: str) -> str:
    """A QR code of ``text`` for a terminal, drawn with ANSI colours (dark on light)."""
    buffer = io.StringIO()
    segno.make(text, error="m").terminal(out=buffer, compact=True, border=2)
    return buffer.getvalue()
