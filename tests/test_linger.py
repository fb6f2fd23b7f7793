"""airgnn_mesh/mesh/transport/linger.py: the router's links lose Zenoh's 10 s SO_LINGER, nothing else changes."""

from __future__ import annotations

import os
import socket
import struct
import sys

import pytest

from airgnn_mesh.mesh.transport.linger import LingerOff, linger_off
from airgnn_mesh.mesh.transport.waiting import wait_until

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/self/fd is Linux's")


def _linger(sock: socket.socket) -> tuple[int, int]:
    return struct.unpack("ii", sock.getsockopt(socket.SOL_SOCKET, socket.SO_LINGER, 8))


def _pair() -> tuple[socket.socket, socket.socket, socket.socket]:
    server = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(server.getsockname())
    accepted, _ = server.accept()
    return server, client, accepted


def test_scan_turns_linger_off_on_tcp_sockets_and_leaves_them_working():
    server, client, accepted = _pair()
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    read_end, write_end = os.pipe()
    try:
        for s in (client, accepted):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 10))  # what Zenoh sets
        guard = LingerOff()
        changed = guard.scan()
        assert changed >= 2 and guard.changed == changed  # (other tests' sockets may be open too)
        assert _linger(client)[0] == 0 and _linger(accepted)[0] == 0
        assert guard.scan() == 0  # nothing left to change
        client.sendall(b"still connected")  # the descriptors were used through duplicates, never closed
        assert accepted.recv(64) == b"still connected"
        assert linger_off(udp.fileno()) is None and linger_off(read_end) is None  # UDP, a pipe: untouched
        assert linger_off(client.fileno()) is False  # already off
        accepted.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 10))
        assert guard.scan() == 1  # set again soon after it was first seen (Zenoh sets it after the TLS handshake)
    finally:
        for s in (server, client, accepted, udp):
            s.close()
        os.close(read_end)
        os.close(write_end)


def test_guard_thread_changes_a_socket_opened_after_it_started():
    with LingerOff(interval_s=0.02) as guard:
        server, client, accepted = _pair()
        try:
            accepted.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 10))
            wait_until(lambda: _linger(accepted)[0] == 0, 5.0, "the guard's thread to turn linger off")
            assert guard.changed >= 1
        finally:
            for s in (server, client, accepted):
                s.close()
    assert not guard._thread.is_alive()
