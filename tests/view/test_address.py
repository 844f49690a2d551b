"""``--host`` checked before the viewer starts: the URL it prints is where it listens, a binding other
machines reach is warned about, and a bad host fails at once (real sockets, no server)."""

from __future__ import annotations

import socket
import time

import pytest

from aarmvs.errors import AarmvsError
from aarmvs.view.address import RESOLVE_SECONDS, check_host


def _has_ipv6() -> bool:
    try:
        with socket.socket(socket.AF_INET6) as probe:
            probe.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.parametrize(("host", "url", "listens", "warns"), [
    ("127.0.0.1", "http://127.0.0.1:8080", "127.0.0.1:8080", False),
    ("localhost", "http://127.0.0.1:8080", "127.0.0.1:8080", False),
    ("", "http://127.0.0.1:8080", "every interface (0.0.0.0:8080)", True),
    ("0.0.0.0", "http://127.0.0.1:8080", "every IPv4 interface (0.0.0.0:8080)", True),
    ("::", "http://[::1]:8080", "every IPv6 interface ([::]:8080)", True),
])  # fmt: skip
def test_each_host_says_where_it_listens(host, url, listens, warns) -> None:
    binding = check_host(host)
    assert binding.url(8080) == url and binding.described(8080) == listens
    warning = binding.warning(8080)
    assert (warning is not None) == warns
    if warns:
        assert "anyone who can reach this machine" in warning and listens in warning


def test_an_ipv6_loopback_is_bracketed_and_not_warned() -> None:
    if not _has_ipv6():
        pytest.skip("this machine has no IPv6 loopback")
    binding = check_host("::1")
    assert binding.url(9000) == "http://[::1]:9000" and binding.warning(9000) is None


@pytest.mark.parametrize(("host", "message"), [
    ("999.1.1.1", "not an IP address"),
    ("1.2.3", "not an IP address"),
    ("fe80:::zz", "not an IP address"),
    ("192.0.2.1", "cannot listen on 192.0.2.1"),  # TEST-NET-1: never an address of this machine
    ("no-such-host.invalid", "does not resolve"),
])  # fmt: skip
def test_bad_hosts_fail_at_once_with_one_line(host, message) -> None:
    start = time.perf_counter()
    with pytest.raises(AarmvsError, match=message) as caught:
        check_host(host)
    assert str(caught.value).startswith(f"--host {host!r}") and "\n" not in str(caught.value)
    assert time.perf_counter() - start < RESOLVE_SECONDS + 1
