"""Where the app can be reached: the URLs other machines use when it is bound beyond loopback."""

from __future__ import annotations


def host_addresses() -> list[str]:
    """This machine's non-loopback IPv4 addresses (best effort, no network traffic)."""
    import socket

    addrs: set[str] = set()
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            addrs.add(str(info[4][0]))
    except OSError:
        pass
    try:  # the address of the default route, found without sending anything
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))
            addrs.add(s.getsockname()[0])
    except OSError:
        pass
    return sorted(a for a in addrs if not a.startswith("127."))


def network_urls(host: str, port: int, query: str = "") -> list[str]:
    """Where other machines reach a server bound to ``host``:``port``: the host's addresses when
    bound to all of them (0.0.0.0), the bound address when it is not loopback, nothing for loopback."""
    if host in ("127.0.0.1", "localhost", "::1"):
        return []
    if host not in ("0.0.0.0", "", "::"):
        return [f"http://{host}:{port}{query}"]
    return [f"http://{a}:{port}{query}" for a in host_addresses()]
