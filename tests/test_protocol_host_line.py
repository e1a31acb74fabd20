"""The firmware side: parse_host_line checks a received line as Marlin 2 does.

Includes the property tests (frame -> parse round-trips, any single corrupted byte is caught)
and the measurement behind docs/printer.md's residual-risk statement: how many lines with several
corrupted bytes slip past the 8-bit XOR checksum.
"""

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from gatekeeper.printer.protocol import MAX_LINE_LENGTH, frame, line_error_replies, parse_host_line

# Printable G-code text without the bytes framing forbids ('*') or the firmware cuts at (';').
COMMAND_TEXT = st.text(
    alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E, blacklist_characters="*;"),
    min_size=1, max_size=60,
).map(str.strip).filter(bool)


def test_a_good_numbered_line():
    line = parse_host_line(frame(12, "G1 X10 Y20 E0.5"), last_line_no=11)
    assert line.valid and line.error is None
    assert (line.line_no, line.command) == (12, "G1 X10 Y20 E0.5")


def test_wrong_line_number_is_reported_before_the_checksum():
    good = frame(12, "G1 X1")
    assert parse_host_line(good, last_line_no=10).error == "line_number"
    # Both wrong: Marlin checks the number first.
    bad_cs = good.replace(b"G1 X1", b"G1 X2")
    assert parse_host_line(bad_cs, last_line_no=10).error == "line_number"
    assert parse_host_line(bad_cs, last_line_no=11).error == "checksum"


def test_numbered_line_without_checksum():
    line = parse_host_line(b"N3 G28\n", last_line_no=2)
    assert not line.valid and line.error == "no_checksum"


def test_unchecked_when_no_expected_number_is_given():
    assert parse_host_line(frame(99, "G28")).valid
    assert parse_host_line(frame(99, "G28")[:-3] + b"0\n").error == "checksum"


def test_m110_skips_the_number_check_and_its_own_n_wins():
    line = parse_host_line(frame(0, "M110 N5"), last_line_no=1234)
    assert line.valid and line.resets_line_no and line.line_no == 5
    bare = parse_host_line(frame(7, "M110"), last_line_no=0)
    assert bare.valid and bare.line_no == 7


def test_unnumbered_lines_are_taken_unchecked():
    line = parse_host_line(b"M105\r\n", last_line_no=50)
    assert line.valid and line.line_no is None and line.command == "M105"
    # A '*' without a leading N is not checked either (Marlin only checks numbered lines).
    assert parse_host_line(b"G1 X1*0\n").valid


def test_blank_and_comment_lines_are_empty():
    assert parse_host_line(b"\n").empty
    assert parse_host_line(b"   ; just a comment\n").empty


def test_leading_spaces_and_comments_are_dropped_before_checking():
    framed = frame(4, "G1 X1")
    spaced = b"   " + framed[:-1] + b" ; note\n"
    line = parse_host_line(spaced, last_line_no=3)
    assert line.valid and line.command == "G1 X1"


def test_comment_before_the_star_loses_the_checksum():
    assert parse_host_line(b"N4 G1 X1 ;c*12\n", last_line_no=3).error == "no_checksum"


def test_over_long_lines_are_cut_like_the_firmware_does():
    payload = "M117 " + "A" * 120
    body = f"N1 {payload}".encode()
    from gatekeeper.printer.protocol import checksum
    raw = body + b"*" + str(checksum(body)).encode() + b"\n"
    line = parse_host_line(raw, last_line_no=0)
    assert not line.valid and line.error == "no_checksum"  # the '*' was past byte 95
    assert len(line.command) < MAX_LINE_LENGTH


def test_nul_ends_the_line():
    raw = frame(2, "G1 X1")
    assert parse_host_line(raw[:3] + b"\0" + raw[4:], last_line_no=1).error == "no_checksum"


def test_line_error_replies_are_marlins_text():
    assert line_error_replies("checksum", 41) == ["Error:checksum mismatch, Last Line: 41", "Resend: 42"]
    assert line_error_replies("line_number", 0) == [
        "Error:Line Number is not Last Line Number+1, Last Line: 0", "Resend: 1"]
    assert line_error_replies("no_checksum", 3)[0] == "Error:No Checksum with line number, Last Line: 3"


@settings(max_examples=300, deadline=None)
@given(line_no=st.integers(min_value=0, max_value=10_000_000), command=COMMAND_TEXT)
def test_frame_then_parse_round_trips(line_no, command):
    raw = frame(line_no, command)  # at most 60 + 9 + 5 bytes: always inside Marlin's buffer
    line = parse_host_line(raw, last_line_no=line_no - 1)
    assert line.valid, (raw, line)
    assert line.line_no == line_no
    assert line.command == command


@settings(max_examples=500, deadline=None)
@given(
    line_no=st.integers(min_value=1, max_value=999_999),
    command=COMMAND_TEXT.filter(lambda c: "M110" not in c and len(c) < 60),
    data=st.data(),
)
def test_any_single_corrupted_byte_is_caught(line_no, command, data):
    """Every byte after the leading N is protected: a changed byte is rejected, or (strtol on a
    checksum of 0 reads '*x' as 0) the line taken is still exactly the line sent."""
    raw = frame(line_no, command)
    position = data.draw(st.integers(min_value=1, max_value=len(raw) - 2), label="position")
    replacement = data.draw(
        st.integers(min_value=0, max_value=255).filter(lambda b: b != raw[position] and b not in (10, 13)),
        label="byte",
    )
    corrupted = raw[:position] + bytes([replacement]) + raw[position + 1:]
    for expected in (line_no - 1, None):
        line = parse_host_line(corrupted, last_line_no=expected)
        assert (not line.valid) or (line.line_no, line.command) == (line_no, command), (corrupted, line)


def _corrupt_command_bytes(raw: bytes, count: int, rng: random.Random) -> bytes:
    """Replace `count` distinct bytes of the command (between 'N<n> ' and '*') with other bytes."""
    start = raw.index(b" ") + 1
    stop = raw.rindex(b"*")
    data = bytearray(raw)
    for position in rng.sample(range(start, stop), count):
        data[position] = rng.choice([b for b in range(256) if b not in (10, 13, data[position])])
    return bytes(data)


def undetected_rate(trials: int, seed: int) -> tuple[int, int]:
    """(lines accepted with a changed command, lines corrupted) for 2..4 corrupted bytes each."""
    rng = random.Random(seed)
    slipped = 0
    for i in range(trials):
        command = f"G1 X{rng.uniform(0, 200):.3f} Y{rng.uniform(0, 200):.3f} E{rng.uniform(0, 5):.5f}"
        raw = frame(i + 1, command)
        corrupted = _corrupt_command_bytes(raw, rng.randint(2, 4), rng)
        line = parse_host_line(corrupted, last_line_no=i)
        if line.valid and line.command != command:
            slipped += 1
    return slipped, trials


def test_about_one_in_256_multi_byte_corruptions_slip_past_the_xor_checksum():
    slipped, trials = undetected_rate(40_000, seed=20261212)
    rate = slipped / trials
    print(f"\nundetected multi-byte corruptions: {slipped}/{trials} = 1 in {trials / max(slipped, 1):.0f}")
    # An 8-bit XOR misses a random multi-byte change with probability 1/255 (bytes ';' and NUL
    # are caught by structure, a little less); the measurement must be close to that.
    assert 0.7 / 256 < rate < 1.4 / 256
