"""Device proxies: requests time out, re-send a bounded number of times, fail in words;
scale readings count only from the mark on."""

from __future__ import annotations

from cellctl.bus import Bus
from cellctl.bus import channels as ch
from cellctl.controller.clock import FakeClock
from cellctl.controller.devices import DONE, FAILED, PENDING, Request, Scales
from cellctl.msgs import scale_reading_t


def test_request_retries_then_fails_with_the_count_of_tries():
    clock = FakeClock()
    sent: list[float] = []
    req = Request("asking", lambda: sent.append(clock.monotonic()), lambda: (PENDING, ""),
                  timeout_s=1.0, retries=2, clock=clock).start()
    for _ in range(40):
        clock.advance(0.1)
        req.poll()
    assert req.outcome == FAILED and len(sent) == 3
    assert req.reason == "asking: no answer within 1 s after 3 tries"
    assert [round(t - sent[0], 1) for t in sent] == [0.0, 1.0, 2.0]


def test_request_done_on_the_second_try():
    clock = FakeClock()
    sent: list[int] = []
    req = Request("x", lambda: sent.append(1), lambda: (DONE, "") if len(sent) == 2
                  else (PENDING, ""), timeout_s=0.5, retries=3, clock=clock).start()
    while req.poll() == PENDING:
        clock.advance(0.1)
    assert req.outcome == DONE and len(sent) == 2


def test_a_device_fault_fails_at_once_without_retry():
    clock = FakeClock()
    sent: list[int] = []
    req = Request("x", lambda: sent.append(1), lambda: (FAILED, "x: drive fault"),
                  timeout_s=5.0, retries=3, clock=clock).start()
    assert req.poll() == FAILED and req.reason == "x: drive fault" and len(sent) == 1


def _reading(mass: float, status: int = scale_reading_t.STABLE) -> scale_reading_t:
    msg = scale_reading_t()
    msg.status, msg.mass_g = status, mass
    return msg


def test_scales_count_only_stable_readings_after_the_mark():
    clock = FakeClock()
    bus = Bus("memq://")
    scales = Scales(bus, clock)
    scales.mark(delay_s=0.5)
    for tray in "ab":
        bus.publish(ch.SCALE_READING[tray], _reading(100.0))
    bus.drain()
    assert not scales.settled(1)                 # arrived before the settle delay
    clock.advance(0.6)
    for tray in "ab":
        bus.publish(ch.SCALE_READING[tray], _reading(120.0))
    bus.publish(ch.SCALE_READING["b"], _reading(121.0, scale_reading_t.UNSTABLE))
    bus.drain()
    assert not scales.settled(1)                 # scale b went unstable again
    bus.publish(ch.SCALE_READING["b"], _reading(121.0))
    bus.drain()
    assert scales.settled(1) and not scales.settled(2)
    assert scales.masses() == {"a": 120.0, "b": 121.0}
