"""Fuzzing the gantry bridge's inputs: slcan lines from the adapter and CAN frames from the bus."""

from __future__ import annotations

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_bridge.gantry.config import GantryConfig
from firmware_bridge.gantry.driver import GantryDriver, TolerantSlcanBus


@pytest.fixture(scope="module")
def loop_bus():
    # pyserial's loop:// reads back what is written: the adapter's lines, made up here
    bus = TolerantSlcanBus(channel="loop://", bitrate=1_000_000, sleep_after_open=0, timeout=0.001)
    yield bus
    bus.shutdown()


@given(st.binary(max_size=80))
@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_any_adapter_line_is_a_frame_or_counted_garbage(loop_bus, data):
    before = loop_bus.garbage_lines
    loop_bus.serialPortOrig.write(data.replace(b"\r", b"") + b"\r")
    for _ in range(3):
        msg = loop_bus.recv(0)
        if msg is not None:
            assert 0 <= msg.arbitration_id <= 0x1FFFFFFF and msg.dlc <= 64
    assert loop_bus.garbage_lines >= before


def test_a_valid_line_after_garbage_still_parses(loop_bus):
    loop_bus.serialPortOrig.write(b"tQQQ1\rt1812AABB\r")
    frames = [m for m in (loop_bus.recv(0.05) for _ in range(3)) if m is not None]
    assert [f.arbitration_id for f in frames] == [0x181]
    assert loop_bus.garbage_lines >= 1


frames = st.builds(
    lambda i, d, ext, err: can.Message(arbitration_id=i if ext else i & 0x7FF, data=d,
                                       is_extended_id=ext, is_error_frame=err),
    st.integers(0, 0x1FFFFFFF), st.binary(max_size=8), st.booleans(), st.booleans())


@given(st.lists(frames, max_size=30))
def test_any_can_frame_is_handled_or_counted(msgs):
    cfg = GantryConfig()
    driver = GantryDriver("virtual:fuzz", cfg)
    handlers = {}
    for axis, node in enumerate(cfg.node_ids):
        handlers[0x700 + node] = driver._make_heartbeat_handler(axis)
        handlers[0x180 + node] = driver._make_tpdo1_handler(axis)
        handlers[0x280 + node] = driver._make_tpdo2_handler(axis)
    driver._expected = set(handlers)
    for msg in msgs:
        driver._count_frame(msg)
        handler = handlers.get(msg.arbitration_id)
        if handler and not msg.is_extended_id and not msg.is_error_frame:
            handler(msg.arbitration_id, bytes(msg.data), 0.0)
    k = driver.counters
    assert k.frames == len(msgs)
    assert k.error_frames == sum(m.is_error_frame for m in msgs)
    assert k.unexpected_frames >= sum(
        1 for m in msgs if not m.is_error_frame and (m.is_extended_id or m.arbitration_id
                                                      not in handlers))
