"""Where ``aarmvs view`` listens: the ``--host`` value checked before the server starts, and the address
it really binds said as a URL one can open.

``127.0.0.1``, ``::1`` and ``localhost`` keep the viewer on this machine. ``0.0.0.0``, ``::`` and ``''``
bind every interface (IPv4, IPv6, both); any other address binds that interface. Every binding but a
loopback one makes the reconstruction visible to whoever can reach the machine, which the command says
in a warning. A host that is not an address of this machine, or a name that does not resolve within
:data:`RESOLVE_SECONDS`, is refused with one line instead of a hang.
"""

from __future__ import annotations

import ipaddress
import socket
import threading
from dataclasses import dataclass

from aarmvs.errors import AarmvsError

#: A host name that has not resolved after this long is refused (an unreachable DNS server would hang).
RESOLVE_SECONDS = 3.0
_WILDCARDS = {"": "every interface", "0.0.0.0": "every IPv4 interface", "::": "every IPv6 interface"}


@dataclass(frozen=True)
class Binding:
    """A checked ``--host``: what the server binds and how to reach it."""

    host: str
    """What the server is given (the user's value)."""
    address: str
    """The IP address it resolves to ("0.0.0.0" or "::" for the wildcards)."""
    loopback: bool
    """Only this machine can connect."""

    def url(self, port: int) -> str:
        """A URL that opens the viewer on this machine (the loopback address for the wildcards)."""
        shown = {"": "127.0.0.1", "0.0.0.0": "127.0.0.1", "::": "::1"}.get(self.host, self.address)
        return f"http://{_bracketed(shown)}:{port}"

    def described(self, port: int) -> str:
        """Where it listens, in words: ``127.0.0.1:8080`` or ``every IPv4 interface (0.0.0.0:8080)``."""
        bound = f"{_bracketed(self.address)}:{port}"
        return f"{_WILDCARDS[self.host]} ({bound})" if self.host in _WILDCARDS else bound

    def warning(self, port: int) -> str | None:
        """The warning for a binding other machines can reach, else None."""
        if self.loopback:
            return None
        return (f"the viewer listens on {self.described(port)}: anyone who can reach this machine on port {port} "
                "can see the reconstruction (--host 127.0.0.1 keeps it on this machine)")


def check_host(host: str) -> Binding:
    """``host`` checked: an IP address of this machine, a wildcard, or a name resolving to one; raises
    :class:`AarmvsError` (``--host X: ...``) otherwise, within :data:`RESOLVE_SECONDS`."""
    if host in _WILDCARDS:
        return Binding(host, host or "0.0.0.0", False)
    try:
        address = ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        if all(part.isdigit() for part in host.split(".")) or ":" in host:
            raise AarmvsError(f"--host {host!r}: not an IP address (each IPv4 part is 0-255)") from None
        address = ipaddress.ip_address(_resolve(host))
    _check_bindable(host, address)
    return Binding(host, str(address), address.is_loopback)


def _resolve(host: str) -> str:
    """The first address ``host`` resolves to, in a thread abandoned after :data:`RESOLVE_SECONDS`."""
    found: list = []

    def lookup() -> None:
        try:
            found.append(socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)[0][4][0])
        except (OSError, UnicodeError) as error:
            found.append(error)

    thread = threading.Thread(target=lookup, daemon=True)
    thread.start()
    thread.join(RESOLVE_SECONDS)
    if not found:
        raise AarmvsError(f"--host {host!r}: the name did not resolve within {RESOLVE_SECONDS:g} s")
    if isinstance(found[0], Exception):
        raise AarmvsError(f"--host {host!r}: the name does not resolve ({found[0]})")
    return found[0]


def _check_bindable(host: str, address: ipaddress.IPv4Address | ipaddress.IPv6Address) -> None:
    """Binds a throw-away socket to ``address`` (any port): refuses addresses of other machines at once."""
    family = socket.AF_INET6 if address.version == 6 else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.bind((str(address), 0))
    except OSError as error:
        raise AarmvsError(f"--host {host!r}: cannot listen on {address} ({error.strerror or error}; "
                          "is it an address of this machine?)") from None


def _bracketed(address: str) -> str:
    return f"[{address}]" if ":" in address else address
