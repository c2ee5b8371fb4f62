"""A&D line protocol: every header, error codes, garbage, truncation, units; fuzzed."""

from __future__ import annotations

import contextlib
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.scale.driver import COUNTING, ERROR, OVERLOAD, STABLE, UNSTABLE, observe
from firmware_bridge.scale.protocol import (
    ERROR_CODES,
    Ack,
    ErrorReply,
    LineFramer,
    Reading,
    ScaleParseError,
    encode_command,
    encode_error,
    encode_reading,
    parse_command,
    parse_line,
)


@pytest.mark.parametrize("line, header, value", [
    (b"ST,+00012.34  g\r\n", "ST", 12.34),
    (b"US,-00001.50  g\r\n", "US", -1.5),
    (b"ST,+00001234  g", "ST", 1234.0),
    (b"QT,+00000042 PC\r\n", "QT", 42.0),
])
def test_every_reading_header_parses(line: bytes, header: str, value: float) -> None:
    reply = parse_line(line)
    assert isinstance(reply, Reading)
    assert reply.header == header
    assert reply.value == pytest.approx(value)
    assert reply.raw == line.rstrip(b"\r\n").decode()


def test_overload_line_has_no_value() -> None:
    reply = parse_line(b"OL,+9999999E+19\r\n")
    assert isinstance(reply, Reading) and reply.overload and math.isnan(reply.value)
    assert observe(b"OL,+9999999E+19").status == OVERLOAD


def test_lines_are_17_bytes() -> None:
    assert len(encode_reading("ST", 12.34, decimals=2)) == 17
    assert encode_reading("ST", 12.34, decimals=2) == b"ST,+00012.34  g\r\n"
    assert encode_reading("US", -7) == b"US,-00000007  g\r\n"


@pytest.mark.parametrize("code", sorted(ERROR_CODES))
def test_every_error_code_is_named(code: str) -> None:
    reply = parse_line(encode_error(code))
    assert isinstance(reply, ErrorReply) and reply.code == code
    obs = observe(encode_error(code))
    assert obs.status == ERROR and code in obs.error and ERROR_CODES[code] in obs.error


def test_ack_is_not_a_reading() -> None:
    assert isinstance(parse_line(b"\x06\r\n"), Ack)


@pytest.mark.parametrize("line, words", [
    (b"ST,+0001", "truncated"),
    (b"ST,+00012.34  g  extra", "over-long"),
    (b"XX,+00012.34  g", "unknown header"),
    (b"ST;+00012.34  g", "no comma"),
    (b"ST,+0001A.34  g", "not a number"),
    (b"ST,+0.0.1.34  g", "not a number"),
    (b"ST,*00012.34  g", "does not start with"),
    (b"ST,+00012.34  \xe7", "garbled"),
    (b"ST,+00012.34  ?", "unknown unit"),
    (b"EC,E99", "unknown error reply"),
    (b"", "empty"),
])
def test_bad_lines_raise_a_parse_error_in_words(line: bytes, words: str) -> None:
    with pytest.raises(ScaleParseError, match=words):
        parse_line(line)
    obs = observe(line)
    assert obs.status == ERROR and words in obs.error and math.isnan(obs.mass_g)


def test_wrong_unit_is_an_error_that_names_the_unit() -> None:
    obs = observe(b"ST,+0001.234 kg")
    assert obs.status == ERROR and "'kg'" in obs.error and "expected 'g'" in obs.error


def test_statuses_of_good_lines() -> None:
    assert observe(b"ST,+00000010  g").status == STABLE
    assert observe(b"US,+00000010  g").status == UNSTABLE
    counting = observe(b"QT,+00000010 PC")
    assert counting.status == COUNTING and math.isnan(counting.mass_g)


def test_commands_round_trip_and_unknown_ones_are_refused() -> None:
    for command in ("Q", "S", "SI", "SIR", "C", "Z", "T"):
        assert parse_command(encode_command(command)) == command
    with pytest.raises(ScaleParseError, match="undefined"):
        parse_command(b"XYZ\r\n")
    with pytest.raises(ValueError):
        encode_command("R")


def test_framer_splits_lines_and_cuts_runaway_noise() -> None:
    framer = LineFramer(max_line=20)
    assert framer.feed(b"ST,+00000001  g\r\nUS,+000") == [b"ST,+00000001  g"]
    assert framer.feed(b"00002  g\r\n") == [b"US,+00000002  g"]
    chunks = framer.feed(b"x" * 45)
    assert [len(c) for c in chunks] == [21, 21] and framer.pending() == b"xxx"


@given(st.sampled_from(["ST", "US", "QT"]), st.integers(-9_999_999, 99_999_999))
def test_encode_then_parse_is_identity(header: str, grams: int) -> None:
    unit = " PC" if header == "QT" else "  g"
    reply = parse_line(encode_reading(header, grams, unit))
    assert isinstance(reply, Reading)
    if abs(grams) <= 99_999_999:
        assert reply.value == grams and reply.header == header


@settings(max_examples=400)
@given(st.binary(max_size=40))
def test_fuzz_parse_line_raises_only_the_documented_error(data: bytes) -> None:
    try:
        reply = parse_line(data)
    except ScaleParseError as exc:
        assert str(exc)
        return
    assert isinstance(reply, Reading | ErrorReply | Ack)


@settings(max_examples=200)
@given(st.binary(min_size=15, max_size=15).map(lambda b: b"ST," + b[3:]))
def test_fuzz_observe_never_raises(data: bytes) -> None:
    obs = observe(data)
    assert obs.status in (STABLE, UNSTABLE, OVERLOAD, COUNTING, ERROR)
    assert (obs.status == ERROR) == bool(obs.error) or obs.status == OVERLOAD


@settings(max_examples=200)
@given(st.lists(st.binary(max_size=30), max_size=10))
def test_fuzz_framer_and_command_parser(chunks: list[bytes]) -> None:
    framer = LineFramer()
    for chunk in chunks:
        for line in framer.feed(chunk):
            assert b"\r" not in line and b"\n" not in line and len(line) <= 65
            with contextlib.suppress(ScaleParseError):
                assert parse_command(line) in ("Q", "S", "SI", "SIR", "C", "Z", "T")
