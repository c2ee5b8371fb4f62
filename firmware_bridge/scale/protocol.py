"""A&D EK-i / EW-i RS-232C protocol: pure encode and decode, no I/O (fuzzed in the tests).

The scale sends 17-byte ASCII lines in the A&D standard format::

    ST,+00012.34  g<CR><LF>
    ^^ header: ST stable, US unstable, OL overload, QT counting mode
       ^ comma
        ^^^^^^^^^ 9 data characters: sign, digits, at most one decimal point
                 ^^^ 3-character unit ("  g", " kg", " PC", ...)

An overload reads `OL,+9999999E+19` (the exponent runs into the unit field). Commands
from the PC are `Q` (send now), `S` (send when stable), `SI` (send now), `SIR` (send
continuously), `C` (cancel S/SIR), `Z` (re-zero), `T` (tare), each ended by CR LF. A
command the scale cannot carry out is answered `EC,Exx`; some settings acknowledge a
command with ACK (06h).

Both sides of the wire use this module: the bridge (`parse_line`) and the simulator's
scale emulator (`encode_reading`, `encode_error`, `parse_command`).
"""

from __future__ import annotations

from dataclasses import dataclass

HEADERS = ("ST", "US", "OL", "QT")
COMMANDS = ("Q", "S", "SI", "SIR", "C", "Z", "T")
DATA_LEN = 9
UNIT_LEN = 3
LINE_LEN = 2 + 1 + DATA_LEN + UNIT_LEN  # 15 characters before CR LF, 17 with them
ACK = b"\x06"
MAX_LINE = 64  # longer than any reply the scale sends: the rest is noise
MAX_COMMAND = 8  # characters of the longest command line the scale takes

# The units an EK-i / EW-i can be set to, as they appear in the unit field.
UNITS = {
    "  g": "g", " kg": "kg", " PC": "pieces", "  %": "percent", " OZ": "ounce",
    " lb": "pound", " ct": "carat", " mo": "momme",
}

# A&D error codes (instruction manual, "error codes" of the RS-232C interface; the same
# codes and meanings as in public FX-i drivers). FZ-i models add E20 / E21 (internal and
# calibration mass errors), which a scale on this cell never sends.
ERROR_CODES = {
    "E00": "communications error: a parity, framing or overrun error on the serial line",
    "E01": "undefined command: the scale does not know the command it was sent",
    "E02": "not ready: the scale cannot carry out the command now (e.g. while settling)",
    "E03": "timeout: the command was not completed in time",
    "E04": "excess characters: the command line was too long",
    "E06": "format error: the command's data is not in the expected format",
    "E07": "parameter error: the command's value is out of range",
    "E11": "stability error: the weight did not settle, so zero or tare was refused",
    "E17": "out of range: the value is outside what the scale accepts",
}


class ScaleParseError(ValueError):
    """A line that is not a valid A&D reply; the message says what is wrong with it."""


class ExcessCharacters(ScaleParseError):
    """A command line longer than any command (the scale answers EC,E04)."""


@dataclass(frozen=True)
class Reading:
    header: str             # ST, US, OL or QT
    value: float            # NaN on overload
    unit: str               # the unit field as sent, e.g. "  g"
    raw: str                # the line without CR LF

    @property
    def stable(self) -> bool:
        return self.header == "ST"

    @property
    def overload(self) -> bool:
        return self.header == "OL"


@dataclass(frozen=True)
class ErrorReply:
    code: str               # E00 ... E11
    meaning: str
    raw: str


@dataclass(frozen=True)
class Ack:
    raw: str


Reply = Reading | ErrorReply | Ack


def _printable(raw: bytes) -> str:
    """The line as text for logs and raw_line: non-ASCII bytes as \\xNN, never an exception."""
    return raw.decode("ascii", errors="backslashreplace")


def parse_line(raw: bytes) -> Reply:
    """Decode one line from the scale (CR LF already removed, or still there).

    Returns a Reading, an ErrorReply or an Ack; raises ScaleParseError with the reason
    in words for anything else (garbled, truncated, wrong length, unknown header or unit).
    """
    line = raw[:-2] if raw.endswith(b"\r\n") else raw.rstrip(b"\r\n")
    text = _printable(line)
    if line == ACK:
        return Ack(text)
    if not line:
        raise ScaleParseError("empty line")
    if any(b > 0x7E or (b < 0x20) for b in line):
        raise ScaleParseError(f"garbled line (non-printable bytes): '{text}'")
    if line.startswith(b"EC,"):
        code = line[3:].decode("ascii")
        if code in ERROR_CODES:
            return ErrorReply(code, ERROR_CODES[code], text)
        raise ScaleParseError(f"unknown error reply '{text}'")
    if len(line) != LINE_LEN:
        kind = "truncated" if len(line) < LINE_LEN else "over-long"
        raise ScaleParseError(f"{kind} line ({len(line)} characters, expected {LINE_LEN}): "
                              f"'{text}'")
    s = line.decode("ascii")
    header, comma, data, unit = s[:2], s[2], s[3:3 + DATA_LEN], s[3 + DATA_LEN:]
    if comma != ",":
        raise ScaleParseError(f"no comma after the header: '{text}'")
    if header not in HEADERS:
        raise ScaleParseError(f"unknown header {header!r} in '{text}'")
    if header == "OL":
        if data[0] not in "+-":
            raise ScaleParseError(f"overload line without a sign: '{text}'")
        return Reading(header, float("nan"), unit, text)
    if unit not in UNITS:
        raise ScaleParseError(f"unknown unit {unit!r} in '{text}'")
    return Reading(header, _parse_data(data, text), unit, text)


def _parse_data(data: str, text: str) -> float:
    sign, body = data[0], data[1:]
    if sign not in "+-":
        raise ScaleParseError(f"data field {data!r} does not start with + or -: '{text}'")
    if body.count(".") > 1 or not body.replace(".", "").isdigit() or not body.isascii():
        raise ScaleParseError(f"data field {data!r} is not a number: '{text}'")
    if body.startswith(".") or body.endswith("."):
        raise ScaleParseError(f"data field {data!r} has a misplaced decimal point: '{text}'")
    value = float(body)
    return -value if sign == "-" else value


def encode_reading(header: str, value: float, unit: str = "  g", decimals: int = 0) -> bytes:
    """One 17-byte line as the scale sends it (the emulator's side)."""
    if header not in HEADERS:
        raise ValueError(f"unknown header {header!r}")
    if len(unit) != UNIT_LEN:
        raise ValueError(f"unit field must be 3 characters, got {unit!r}")
    if header == "OL":
        return f"OL,{'-' if value < 0 else '+'}9999999E+19\r\n".encode("ascii")
    sign = "-" if value < 0 else "+"
    width = DATA_LEN - 1
    if decimals > 0:
        body = f"{abs(value):0{width}.{decimals}f}"
    else:
        body = f"{round(abs(value)):0{width}d}"
    if len(body) > width:  # beyond the display: the scale shows overload instead
        return encode_reading("OL", value, unit)
    return f"{header},{sign}{body}{unit}\r\n".encode("ascii")


def encode_error(code: str) -> bytes:
    if code not in ERROR_CODES:
        raise ValueError(f"unknown A&D error code {code!r}")
    return f"EC,{code}\r\n".encode("ascii")


def encode_command(command: str) -> bytes:
    """A command line from the PC (the bridge's side)."""
    if command not in COMMANDS:
        raise ValueError(f"unknown A&D command {command!r}")
    return command.encode("ascii") + b"\r\n"


def parse_command(raw: bytes) -> str:
    """The scale's side: the command in a line from the PC; ExcessCharacters for a line
    longer than any command (answer E04), ScaleParseError for anything else (answer E01)."""
    line = raw.rstrip(b"\r\n").strip(b" ")
    if len(line) > MAX_COMMAND:
        raise ExcessCharacters(f"command line of {len(line)} characters "
                               f"(at most {MAX_COMMAND}): '{_printable(line[:20])}'")
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError as exc:
        raise ScaleParseError(f"garbled command '{_printable(line)}'") from exc
    if text not in COMMANDS:
        raise ScaleParseError(f"undefined command '{text}'")
    return text


class LineFramer:
    """Splits a byte stream into CR LF (or bare LF / CR) ended lines.

    By hand rather than pyserial's `readline()`: that one blocks until a line end or the
    timeout, and the bridge must never block (it serves LCM in the same loop) nor let a
    line without an end grow without bound.

    A run of more than MAX_LINE bytes without an end of line is cut off and reported as
    an over-long fragment, so garbage without line ends cannot grow a buffer forever. With
    `discard_overflow` (the scale's side, which answers one E04 per over-long command) the
    rest of such a run up to its line end is dropped instead of framed as more lines.
    """

    def __init__(self, max_line: int = MAX_LINE, discard_overflow: bool = False) -> None:
        self.max_line = max_line
        self.discard_overflow = discard_overflow
        self._buf = bytearray()
        self._discarding = False

    def feed(self, data: bytes) -> list[bytes]:
        """Lines completed by `data`, each without its line end."""
        out: list[bytes] = []
        for byte in data:
            if byte in (0x0A, 0x0D):
                if self._buf:
                    out.append(bytes(self._buf))
                    self._buf.clear()
                self._discarding = False
                continue
            if self._discarding:
                continue
            self._buf.append(byte)
            if len(self._buf) > self.max_line:
                out.append(bytes(self._buf))
                self._buf.clear()
                self._discarding = self.discard_overflow
        return out

    def pending(self) -> bytes:
        return bytes(self._buf)

    def clear(self) -> None:
        self._buf.clear()
        self._discarding = False
