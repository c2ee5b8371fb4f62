"""Fuzzing every LCM decoder: bad bytes raise a decode error, never crash the process."""

from __future__ import annotations

import importlib
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cellctl.bus import Bus
from cellctl.ops.spy import type_names

TYPES = {name: getattr(importlib.import_module(f"cellctl.msgs.{name}"), name)
         for name in type_names()}
DECODE_ERRORS = (ValueError, struct.error)  # UnicodeDecodeError is a ValueError
FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def fingerprint(cls) -> bytes:
    return cls._get_packed_fingerprint()


def check_decode(cls, data: bytes) -> None:
    try:
        msg = cls.decode(data)
    except DECODE_ERRORS:
        return
    # it decoded: it must then encode again without error
    msg.encode()


@pytest.mark.parametrize("name", sorted(TYPES))
@FUZZ
@given(data=st.binary(max_size=300))
def test_arbitrary_bytes(name, data):
    check_decode(TYPES[name], data)


@pytest.mark.parametrize("name", sorted(TYPES))
@FUZZ
@given(body=st.binary(max_size=400))
def test_right_fingerprint_random_body(name, body):
    cls = TYPES[name]
    check_decode(cls, fingerprint(cls) + body)


@pytest.mark.parametrize("name", sorted(TYPES))
@FUZZ
@given(cut=st.integers(min_value=0, max_value=2000),
       flips=st.lists(st.tuples(st.integers(min_value=0, max_value=2000),
                                st.integers(min_value=1, max_value=255)), max_size=6))
def test_mutated_valid_messages(name, cut, flips):
    cls = TYPES[name]
    data = bytearray(cls().encode())
    for pos, xor in flips:
        if 8 <= pos < len(data):
            data[pos] ^= xor
    check_decode(cls, bytes(data[: max(8, len(data) - cut % max(1, len(data)))]))


@FUZZ
@given(garbage=st.lists(st.binary(max_size=200), min_size=1, max_size=10),
       name=st.sampled_from(sorted(TYPES)))
def test_the_bus_counts_garbage_and_keeps_delivering(garbage, name):
    cls = TYPES[name]
    bus = Bus("memq://")
    got = []
    bus.subscribe("FUZZ", cls, lambda ch, msg: got.append(msg))
    for data in garbage:
        bus.publish_raw("FUZZ", data)
    bus.publish("FUZZ", cls())
    bus.drain()
    valid_garbage = 0
    for data in garbage:
        try:
            cls.decode(data)
            valid_garbage += 1
        except DECODE_ERRORS:
            pass
    assert bus.rejected == len(garbage) - valid_garbage
    assert len(got) == valid_garbage + 1
    assert bus.received == len(got)
