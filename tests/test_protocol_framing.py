"""Host-side framing: checksums, N..*cs lines, M110, comment stripping, the line-length limit."""

import pytest

from gatekeeper.errors import GatekeeperError
from gatekeeper.printer.protocol import (
    MAX_LINE_LENGTH,
    FramingError,
    checksum,
    frame,
    line_reset,
    ok_follows_resend,
    sendable_lines,
    strip_comment,
)


def _xor_by_hand(data: bytes) -> int:
    value = 0
    for byte in data:
        value ^= byte
    return value


@pytest.mark.parametrize("payload", [b"", b"N1 G28", b"N0 M110 N0", b"N123456 G1 X10.5 Y-3 E0.0421 F1800"])
def test_checksum_is_the_xor_of_every_byte(payload):
    assert checksum(payload) == _xor_by_hand(payload)
    assert 0 <= checksum(payload) <= 255


def test_known_checksums_that_hosts_send():
    # Pronterface and OctoPrint open every Marlin connection with this exact line.
    assert frame(0, "M110 N0") == b"N0 M110 N0*125\n"
    assert line_reset(0) == b"N0 M110 N0*125\n"
    assert line_reset(41) == frame(41, "M110 N41")


def test_frame_layout_and_checksum_cover_the_line_number():
    line = frame(7, "  G1 X1  ")
    assert line.startswith(b"N7 G1 X1*") and line.endswith(b"\n")
    body, cs = line[:-1].rsplit(b"*", 1)
    assert int(cs) == checksum(body)
    assert frame(8, "G1 X1") != line  # a different number, a different checksum


@pytest.mark.parametrize("bad", ["", "   ", "G1 X1\nG1 X2", "G1\rX1", "M117 5*3", "M117 héllo"])
def test_frame_refuses_what_cannot_be_one_marlin_line(bad):
    with pytest.raises(FramingError):
        frame(1, bad)


def test_frame_refuses_negative_line_numbers():
    with pytest.raises(FramingError):
        frame(-1, "G28")


def test_line_length_limit_is_marlins_buffer():
    # MAX_CMD_SIZE 96 includes the NUL: 95 bytes before the newline fit, 96 do not.
    prefix = "N1 M117 "
    fits = None
    for n in range(60, 100):
        text = "M117 " + "A" * n
        try:
            framed = frame(1, text)
        except FramingError as exc:
            assert isinstance(exc, GatekeeperError)
            assert "95" in str(exc) and "\n" not in str(exc)
            break
        fits = framed
    assert fits is not None and fits.startswith(prefix.encode())
    assert len(fits) - 1 <= MAX_LINE_LENGTH - 1
    assert len(fits) - 1 >= MAX_LINE_LENGTH - 4  # the longest one that fitted was close to the limit


def test_frame_max_length_is_adjustable_for_firmware_with_longer_buffers():
    text = "M117 " + "B" * 120
    with pytest.raises(FramingError):
        frame(3, text)
    assert frame(3, text, max_length=256).startswith(b"N3 M117 BBB")


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("G1 X10 Y5 ; perimeter", "G1 X10 Y5"),
        (";LAYER:3", ""),
        ("   ", ""),
        ("\tM104 S200\r\n", "M104 S200"),
        ("G1 X1 (paren stays) ; gone", "G1 X1 (paren stays)"),
        ("M117 a;b", "M117 a"),
    ],
)
def test_strip_comment(line, expected):
    assert strip_comment(line) == expected


def test_sendable_lines_drop_blank_and_comment_lines_and_keep_order():
    source = ["; header", "G28 ; home", "", "   ", "G1 Z5", ";end", "M84"]
    assert list(sendable_lines(source)) == ["G28", "G1 Z5", "M84"]


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("Marlin 2.1.2.1 (Feb 10 2024 12:00:00)", True),
        # Marlin 2.0.9.x gcode/queue.cpp flush_and_request_resend prints STR_RESEND and no STR_OK
        ("Marlin 2.0.9.3 (Dec 24 2021 12:00:00)", None),
        ("Prusa-Firmware 3.13.3 based on Marlin", True),
        ("Klipper", False),
        ("Repetier_1.0.3", False),
        ("SomethingElse 1.0", None),
        (None, None),
    ],
)
def test_ok_follows_resend_by_firmware(name, expected):
    assert ok_follows_resend(name) is expected
