"""The Ray that ebenv starts for itself listens on the loopback only (issue 21).

``map_unordered(..., backend="ray")`` without an address starts a local Ray; while its tasks
run, every socket that Ray's processes (the driver and everything it started: GCS, raylet,
workers, agents) listen on is bound to a loopback address. Ray has no protection worth the
name against whoever reaches its ports, so none of them may face the network.
"""

from __future__ import annotations

import ipaddress
import os

import pytest

ray = pytest.importorskip("ray", reason="the ray extra is not installed")
psutil = pytest.importorskip("psutil", reason="psutil (shipped with Ray) lists the sockets")

from ebenv.backends import LOOPBACK, map_unordered  # noqa: E402


def _loopback(ip: str) -> bool:
    address = ipaddress.ip_address(ip.split("%")[0])
    mapped = getattr(address, "ipv4_mapped", None)
    return (mapped or address).is_loopback


def listening_sockets() -> list[tuple[int, str, str, int]]:
    """``(pid, name, ip, port)`` of every listening TCP socket of this process and its descendants."""
    me = psutil.Process()
    found = []
    for proc in [me, *me.children(recursive=True)]:
        try:
            conns = proc.net_connections(kind="inet") if hasattr(proc, "net_connections") else proc.connections("inet")
            name = proc.name()
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        found += [(proc.pid, name, c.laddr.ip, c.laddr.port) for c in conns if c.status == psutil.CONN_LISTEN]
    return found


def test_the_local_ray_listens_on_the_loopback_only():
    if ray.is_initialized():
        pytest.skip("a Ray is already running in this process")
    before = os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER")
    seen = []
    for _, value in map_unordered(abs, [-1, -2], backend="ray", workers=1):  # sockets listed while Ray runs
        seen += listening_sockets()
        assert value in (1, 2)
        node = ray.util.get_node_ip_address()
    assert not ray.is_initialized()  # started here, shut down when done
    assert node == LOOPBACK
    names = {name for _, name, _, _ in seen}
    assert "gcs_server" in names and "raylet" in names, seen
    exposed = [s for s in seen if not _loopback(s[2])]
    assert exposed == [], f"listening beyond the loopback: {exposed}"
    assert os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER") == before  # this process's environment restored
