"""The bus delivers typed messages, survives garbage, and crosses processes via the hub."""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap

import pytest

from cellctl.bus import Bus
from cellctl.msgs import cell_state_t, order_t


def test_garbage_and_wrong_types_are_counted_not_raised(memq_bus: Bus) -> None:
    got: list[str] = []
    memq_bus.subscribe("CELL_STATE", cell_state_t, lambda ch, m: got.append(m.state))
    wrong = order_t()
    memq_bus.publish("CELL_STATE", wrong)          # another type on the channel
    memq_bus.publish_raw("CELL_STATE", b"\x00\x01garbage")
    state = cell_state_t()
    state.state = "HOME"
    memq_bus.publish("CELL_STATE", state)
    memq_bus.drain(0.2)
    assert got == ["HOME"]
    assert memq_bus.rejected == 2
    assert "does not decode" in memq_bus.last_rejection


def test_handler_exception_does_not_stop_the_loop(memq_bus: Bus) -> None:
    calls: list[int] = []

    def handler(ch: str, msg: cell_state_t) -> None:
        calls.append(1)
        raise RuntimeError("boom")

    memq_bus.subscribe("X", cell_state_t, handler)
    memq_bus.publish("X", cell_state_t())
    memq_bus.publish("X", cell_state_t())
    memq_bus.drain(0.2)
    assert len(calls) == 2


@pytest.mark.hub
def test_messages_cross_processes_through_the_hub(hub) -> None:
    bus = Bus(hub.url)
    got: list[int] = []
    bus.subscribe("PING", cell_state_t, lambda ch, m: got.append(m.cycle))
    child = textwrap.dedent(f"""
        import time
        from cellctl.bus import Bus
        from cellctl.msgs import cell_state_t
        bus = Bus("{hub.url}")
        time.sleep(0.3)
        for i in range(5):
            m = cell_state_t(); m.cycle = i
            bus.publish("PING", m)
        time.sleep(0.3)
    """)
    proc = subprocess.Popen([sys.executable, "-c", child])
    assert bus.spin_until(lambda: len(got) == 5, 20.0)
    proc.wait(10)
    assert got == [0, 1, 2, 3, 4]


@pytest.mark.hub
@pytest.mark.parametrize("kind", ["python", "java"])
def test_both_hubs_relay_by_regex_in_order_big_and_small(kind) -> None:
    """The Python hub speaks the Java TCPService's protocol: regex subscriptions (whole
    channel name), unsubscribe, order kept, a camera-sized message, and the Bus sets
    TCP_NODELAY on its tcpq socket (no 40 ms Nagle / delayed-ACK stalls)."""
    from cellctl.bus.hub import Hub

    with Hub(kind=kind) as hub:
        rx, tx = Bus(hub.url), Bus(hub.url)
        sock = socket.socket(fileno=rx.fileno())
        try:
            assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        finally:
            sock.detach()
        got: list[tuple[str, bytes]] = []
        sub = rx.subscribe_raw("CAM.*", lambda ch, data: got.append((ch, data)))
        rx.subscribe_raw("PING", lambda ch, data: got.append((ch, data)))
        rx.drain(0.3)   # let the subscriptions reach the hub
        big = bytes(range(256)) * (4 * 1024 * 1024 // 256)
        tx.publish_raw("CAMERA_FRAME", big)
        for i in range(50):
            tx.publish_raw("PING", bytes([i]))
        tx.publish_raw("XCAM", b"not mine: the regex must match the whole name")
        assert rx.spin_until(lambda: len(got) == 51, 10.0)
        assert got[0] == ("CAMERA_FRAME", big)
        assert [d[0] for _, d in got[1:]] == list(range(50))
        rx.unsubscribe(sub)
        rx.drain(0.3)
        tx.publish_raw("CAMERA_FRAME", b"after unsubscribe")
        tx.publish_raw("PING", b"last")
        assert rx.spin_until(lambda: got[-1] == ("PING", b"last"), 10.0)
        assert ("CAMERA_FRAME", b"after unsubscribe") not in got
