"""G-code safety checks: build volume, temperatures, printer/nozzle match, refused commands,
truncation; and .bgcode decoding."""

from __future__ import annotations

import struct
import zlib

import pytest

from gatekeeper.errors import GcodeError
from gatekeeper.gcode import synth
from gatekeeper.gcode.analysis import analyze_gcode
from gatekeeper.gcode.bgcode import write_bgcode
from gatekeeper.gcode.checks import check_gcode, hold_reasons, same_printer_model
from gatekeeper.gcode.parse import GcodeParser, read_settings
from gatekeeper.judge import JudgeOptions, judge_job
from gatekeeper.profile import PrinterProfile, resolve_resolution

MK4 = PrinterProfile(name="test-mk4", display_name="Test MK4", technology="fdm", firmware="prusa",
                     layer_height_mm=0.2, xy_mm=0.4, nozzle_diameter_mm=0.4, build_volume_mm=[250, 210, 220],
                     max_hotend_c=290, max_bed_c=120, printer_model="MK4")
LINE_CHECKS = {"gcode.framing", "gcode.line_length", "gcode.placeholders", "gcode.hidden_moves"}  # printer-independent, like the next two


def _job(tmp_path, name, **kw):
    return synth.write_gcode(synth.SliceJob(synth.box(12, 12), height_mm=1.0, **kw), tmp_path / f"{name}.gcode")


def _by_name(results):
    return {r.name: r for r in results}


def test_a_good_job_passes_every_check(tmp_path):
    results = check_gcode(_job(tmp_path, "ok"), profile=MK4)
    assert {r.name for r in results} == {"gcode.build_volume", "gcode.hotend_temperature", "gcode.bed_temperature",
                                         "gcode.printer_model", "gcode.nozzle", "gcode.forbidden_commands",
                                         "gcode.complete", *LINE_CHECKS}
    assert all(r.passed for r in results), hold_reasons(results)


def test_a_move_outside_the_volume_is_held_with_its_line(tmp_path):
    path = _job(tmp_path, "out", extra_end=["G1 X270 Y100 F3000"])
    r = _by_name(check_gcode(path, profile=MK4))["gcode.build_volume"]
    assert not r.passed and r.severity == "hold"
    line = next(i for i, text in enumerate(path.read_text().splitlines(), 1) if text.startswith("G1 X270"))
    assert r.sentence.startswith(f"line {line} moves to x 270.0")
    # a purge line a few mm in front of the bed is inside the allowance; beyond it, held
    purge = _job(tmp_path, "purge", extra_start=["G1 X5 Y-4 F3000", "G1 X60 Y-4 E8"])
    assert _by_name(check_gcode(purge, profile=MK4))["gcode.build_volume"].passed
    assert not _by_name(check_gcode(purge, profile=MK4, purge_allowance_mm=2))["gcode.build_volume"].passed
    # too high
    tall = _job(tmp_path, "tall", extra_end=["G1 Z230"])
    assert "z 230.00" in _by_name(check_gcode(tall, profile=MK4))["gcode.build_volume"].sentence


def test_forbidden_commands_are_refused_unless_allowed(tmp_path):
    path = _job(tmp_path, "forb", extra_start=["M500 ; save", "M92 E415"], extra_end=["M112"])
    r = _by_name(check_gcode(path, profile=MK4))["gcode.forbidden_commands"]
    assert not r.passed and r.measured == "M112, M500, M92"
    assert "M500 writes the settings to EEPROM; refused" in r.sentence
    allowed = _by_name(check_gcode(path, profile=MK4, allow=["m500", "M92", "M112"]))["gcode.forbidden_commands"]
    assert allowed.passed and "allowed by the config" in allowed.sentence
    for code in ("M501", "M502", "M997", "M28 job.gco", "M29", "M30 old.gco", "M851 Z-0.8", "M206 X2", "M303 E0 S200 C8"):
        res = _by_name(check_gcode(_job(tmp_path, "one", extra_start=[code]), profile=MK4))["gcode.forbidden_commands"]
        assert not res.passed and code.split()[0] in res.sentence


def test_truncated_files_are_held(tmp_path):
    cut = _job(tmp_path, "cut", truncate=True)  # last line "G1 X12.5 Y3" without its newline
    r = _by_name(check_gcode(cut, profile=MK4))["gcode.complete"]
    assert not r.passed and "cut in the middle" in r.sentence and "G1 X12.5 Y3" in r.sentence
    # cut at a line end in the middle of the body: no end sequence, no config block
    full = _job(tmp_path, "full").read_text().splitlines()
    half = tmp_path / "half.gcode"
    half.write_text("\n".join(full[: len(full) // 2]) + "\n")
    r = _by_name(check_gcode(half, profile=MK4))["gcode.complete"]
    assert not r.passed and "no end sequence" in r.sentence
    # cut inside the config block at the end
    cfg = tmp_path / "cfg.gcode"
    cfg.write_text("\n".join(full[:-3]) + "\n")
    r = _by_name(check_gcode(cfg, profile=MK4))["gcode.complete"]
    assert not r.passed and "config block" in r.sentence
    # a held job says so in the verdict of the analysis too
    rep = judge_job(None, half, JudgeOptions(profile=MK4)).report
    assert rep.verdict.decision == "hold" and any("truncated" in x for x in rep.verdict.reasons)
    # the config's allow list reaches the checks that ride on the analysis
    allowed = _job(tmp_path, "allowed", extra_start=["M500"])
    assert judge_job(None, allowed, JudgeOptions(profile=MK4, allow=("M500",))).report.verdict.decision == "release"


def test_temperatures_printer_model_and_nozzle(tmp_path):
    hot = _by_name(check_gcode(_job(tmp_path, "hot", temperature_c=300, bed_temperature_c=130), profile=MK4))
    assert not hot["gcode.hotend_temperature"].passed and hot["gcode.hotend_temperature"].measured == 300
    assert "above the printer's limit of 290 °C" in hot["gcode.hotend_temperature"].sentence
    assert not hot["gcode.bed_temperature"].passed
    other = _by_name(check_gcode(_job(tmp_path, "mini", printer_model="MINI", nozzle_mm=0.6), profile=MK4))
    assert not other["gcode.printer_model"].passed
    assert other["gcode.printer_model"].sentence.startswith("sliced for a MINI (M862.3 at line")
    assert not other["gcode.nozzle"].passed and "0.6 mm nozzle" in other["gcode.nozzle"].sentence
    # without M862 lines, the slicer settings are read instead
    plain = tmp_path / "plain.gcode"
    plain.write_text("\n".join(ln for ln in (tmp_path / "mini.gcode").read_text().splitlines() if not ln.startswith("M862")) + "\n")
    res = _by_name(check_gcode(plain, profile=MK4))
    assert not res["gcode.printer_model"].passed and "; printer_model" in res["gcode.printer_model"].sentence
    # Prusa's input-shaper suffix is the same printer; an MK3S is not
    is_printer = MK4.model_copy(update={"printer_model": "MK4IS"})
    assert _by_name(check_gcode(_job(tmp_path, "mk4"), profile=is_printer))["gcode.printer_model"].passed
    mk3 = MK4.model_copy(update={"printer_model": "MK3S"})
    assert not _by_name(check_gcode(_job(tmp_path, "mk4"), profile=mk3))["gcode.printer_model"].passed


def test_checks_join_the_analysis_verdict(tmp_path):
    path = _job(tmp_path, "both", extra_end=["M502"])
    rep = judge_job(None, path, JudgeOptions(profile=MK4)).report
    assert rep.verdict.decision == "hold"
    assert any("M502 resets the settings to factory defaults" in x for x in rep.verdict.reasons)
    assert {r.name for r in rep.verdict.rules} >= {"gcode.forbidden_commands", "gcode.build_volume"}


def test_bgcode_deflate_and_plain_blocks_decode_to_the_same_analysis(tmp_path):
    text_path = _job(tmp_path, "bg")
    text = text_path.read_bytes()
    ref = analyze_gcode(text_path, resolution=resolve_resolution()).report
    for compression in (0, 1):
        bg = write_bgcode(tmp_path / f"job{compression}.bgcode", text, printer={"printer_model": "MK4",
                          "nozzle_diameter": "0.4"}, slicer={"layer_height": "0.2", "extrusion_width": "0.45"},
                          compression=compression, block_bytes=4000)
        settings = read_settings(bg)
        assert settings["printer_model"] == "MK4" and settings["layer_height_mm"] == 0.2
        rep = analyze_gcode(bg, resolution=resolve_resolution()).report
        assert rep.model.format == "bgcode"
        assert rep.model.points == ref.model.points
        assert (rep.solid.bodies, rep.solid.holes, rep.empty.watertight) == (ref.solid.bodies, ref.solid.holes, True)
        assert GcodeParser(bg).summary is not None
        assert all(r.passed for r in check_gcode(bg, profile=MK4))


def _first_gcode_block_offset(data: bytes) -> int:
    pos = 10
    while True:
        btype, comp, usize = struct.unpack("<HHI", data[pos:pos + 8])
        csize = usize if comp == 0 else struct.unpack("<I", data[pos + 8:pos + 12])[0]
        if btype == 1:
            return pos
        pos += (8 if comp == 0 else 12) + 2 + csize + 4


def _heatshrink_encode(data: bytes, window_bits: int, lookahead_bits: int = 4) -> bytes:
    """A small greedy heatshrink encoder (test-only): literals and back-references."""
    bits: list[int] = []

    def put(value: int, width: int) -> None:
        bits.extend((value >> (width - 1 - k)) & 1 for k in range(width))

    window, longest = 1 << window_bits, 1 << lookahead_bits
    last: dict[bytes, list[int]] = {}
    i = 0
    while i < len(data):
        best_len, best_off = 0, 0
        for j in reversed(last.get(data[i:i + 3], [])[-8:]):
            if i - j > window:
                break
            n = 0
            while n < longest and i + n < len(data) and data[j + n] == data[i + n]:
                n += 1
            if n > best_len:
                best_len, best_off = n, i - j
        if best_len >= 3:
            put(0, 1)
            put(best_off - 1, window_bits)
            put(best_len - 1, lookahead_bits)
            step = best_len
        else:
            put(1, 1)
            put(data[i], 8)
            step = 1
        for k in range(i, i + step):
            last.setdefault(data[k:k + 3], []).append(k)
        i += step
    bits.extend([0] * (-len(bits) % 8))
    return bytes(int("".join(map(str, bits[k:k + 8])), 2) for k in range(0, len(bits), 8))


def _meatpack_encode(text: bytes, no_spaces: bool) -> bytes:
    """MeatPack (test-only): signal + enable packing (+ no spaces), then two characters a byte."""
    table = bytearray(b"0123456789. \nGX")
    out = bytearray(b"\xff\xff\xfb")
    if no_spaces:
        out += b"\xff\xff\xf7"
        table[11] = ord("E")
        text = text.replace(b" ", b"")
    code = {c: k for k, c in enumerate(table)}
    if len(text) % 2:
        text += b"\n"
    for a, b in zip(text[0::2], text[1::2]):
        lo, hi = code.get(a, 15), code.get(b, 15)
        out.append(lo | hi << 4)
        if lo == 15:
            out.append(a)
        if hi == 15:
            out.append(b)
    return bytes(out)


def _bgcode_file(path, gcode: bytes, *, compression: int, encoding: int, window_bits: int = 12) -> None:
    """A .bgcode with printer/print/slicer metadata and one G-code block, compressed as asked."""
    out = bytearray(b"GCDE" + struct.pack("<IH", 1, 1))

    def block(btype: int, payload: bytes, comp: int, enc: int) -> None:
        packed = payload if comp == 0 else (zlib.compress(payload) if comp == 1 else _heatshrink_encode(payload, window_bits))
        header = struct.pack("<HHI", btype, comp, len(payload)) + (b"" if comp == 0 else struct.pack("<I", len(packed)))
        params = struct.pack("<H", enc)
        out.extend(header + params + packed + struct.pack("<I", zlib.crc32(packed, zlib.crc32(params, zlib.crc32(header)))))

    block(3, b"printer_model=MK4\nnozzle_diameter=0.4\n", 1, 0)
    block(4, b"", 0, 0)
    block(2, b"layer_height=0.2\nextrusion_width=0.45\n", 1, 0)
    payload = gcode if encoding == 0 else _meatpack_encode(gcode, no_spaces=encoding == 1)
    block(1, payload, compression, encoding)
    path.write_bytes(bytes(out))


@pytest.mark.parametrize("compression,encoding,window", [(2, 0, 11), (3, 0, 12), (0, 1, 12), (3, 2, 12)])
def test_bgcode_heatshrink_and_meatpack_decode_like_the_text(tmp_path, compression, encoding, window):
    text_path = _job(tmp_path, "src")
    text = text_path.read_bytes()
    ref = analyze_gcode(text_path, resolution=resolve_resolution()).report
    bg = tmp_path / "job.bgcode"
    _bgcode_file(bg, text, compression=compression, encoding=encoding, window_bits=window)
    rep = analyze_gcode(bg, resolution=resolve_resolution()).report
    assert rep.model.format == "bgcode"
    assert rep.model.points == ref.model.points and rep.layers == ref.layers
    assert rep.empty.watertight is True and rep.solid.bodies == 1
    results = {r.name: r for r in check_gcode(bg, profile=MK4)}
    assert all(r.passed for r in results.values()), hold_reasons(results.values())
    assert results["gcode.printer_model"].measured == "MK4"  # M862.3 survives MeatPack


def test_bgcode_damage_is_a_clear_error(tmp_path):
    text = _job(tmp_path, "hs").read_bytes()
    bg = write_bgcode(tmp_path / "ok.bgcode", text, compression=1)
    data = bytearray(bg.read_bytes())
    at = _first_gcode_block_offset(bytes(data))
    bad = bytearray(data)
    bad[at + 20] ^= 0xFF
    (tmp_path / "bad.bgcode").write_bytes(bytes(bad))
    with pytest.raises(GcodeError, match="fails its CRC32 check") as err:
        list(GcodeParser(tmp_path / "bad.bgcode").blocks())
    assert "bad.bgcode" in str(err.value) and "\n" not in str(err.value)
    cut = tmp_path / "cut.bgcode"
    cut.write_bytes(bytes(data[: at + 40]))
    with pytest.raises(GcodeError, match="truncated: block"):
        analyze_gcode(cut, resolution=resolve_resolution())
    # an unknown encoding is refused by number
    odd = bytearray(data)
    struct.pack_into("<H", odd, at + 12, 7)
    _, _, usize, csize = struct.unpack("<HHII", odd[at:at + 12])
    end = at + 12 + 2 + csize
    struct.pack_into("<I", odd, end, zlib.crc32(bytes(odd[at + 12:end]), zlib.crc32(bytes(odd[at:at + 12]))))
    (tmp_path / "odd.bgcode").write_bytes(bytes(odd))
    with pytest.raises(GcodeError, match="unknown encoding 7"):
        list(GcodeParser(tmp_path / "odd.bgcode").blocks())


def test_checks_run_without_a_profile_and_with_a_profile(tmp_path, monkeypatch):
    from gatekeeper.profile import load_profile

    path = _job(tmp_path, "bare", extra_end=["M997"])
    assert analyze_gcode(path, resolution=resolve_resolution()).checks == []  # the analysis alone checks nothing
    rep = judge_job(None, path, JudgeOptions()).report
    names = {r.name for r in rep.verdict.rules if r.name.startswith("gcode.")}
    assert names == {"gcode.forbidden_commands", "gcode.complete", *LINE_CHECKS}  # no printer: no volume/temperature limits
    assert rep.verdict.decision == "hold" and "M997 starts a firmware update" in rep.verdict.reasons[0]
    (tmp_path / "profiles").mkdir()
    (tmp_path / "profiles" / "tiny.toml").write_text(
        'display_name = "Tiny"\ntechnology = "fdm"\nfirmware = "marlin"\nlayer_height_mm = 0.2\nxy_mm = 0.4\n'
        'nozzle_diameter_mm = 0.4\nbuild_volume_mm = [80, 80, 80]\nmax_hotend_c = 260\nmax_bed_c = 100\n')
    monkeypatch.setenv("GATEKEEPER_PROFILES", str(tmp_path / "profiles"))
    rep = judge_job(None, _job(tmp_path, "ok"), JudgeOptions(profile=load_profile("tiny"))).report  # at x 94-106: off this bed
    by_name = {r.name: r for r in rep.verdict.rules}
    assert not by_name["gcode.build_volume"].passed and "80 x 80 x 80 mm" in by_name["gcode.build_volume"].sentence
    assert rep.verdict.decision == "hold"


def _libbgcode(src, dst, compression: str, encoding: str):
    """Binarize with Prusa's libbgcode (the writer PrusaSlicer uses): CRC32, deflate metadata."""
    import pybgcode

    cfg = pybgcode.get_config()
    cfg.compression.gcode = getattr(pybgcode.CompressionType, compression)
    cfg.gcode_encoding = getattr(type(cfg.gcode_encoding), encoding)
    fin, fout = pybgcode.open(str(src), "r"), pybgcode.open(str(dst), "wb")
    try:
        result = pybgcode.from_ascii_to_binary(fin, fout, cfg)
    finally:
        pybgcode.close(fin)
        pybgcode.close(fout)
    assert result == pybgcode.EResult.Success, pybgcode.translate_result(result)


@pytest.mark.parametrize("compression,encoding", [("Heatshrink_12_4", "MeatPackComments"),  # PrusaSlicer's default
                                                  ("Heatshrink_11_4", "MeatPack"), ("Deflate", "none")])
def test_bgcode_written_by_libbgcode(tmp_path, compression, encoding):
    """Binary G-code from Prusa's own writer decodes to the same analysis as the text."""
    import pybgcode

    text_path = _job(tmp_path, "ref")
    ref = analyze_gcode(text_path, resolution=resolve_resolution()).report
    bg = tmp_path / "ref.bgcode"
    _libbgcode(text_path, bg, compression, encoding)
    # libbgcode moves the config block into the slicer metadata block: read_settings finds it there
    settings = read_settings(bg)
    assert (settings["layer_height_mm"], settings["nozzle_diameter_mm"], settings["printer_model"]) == (0.2, 0.4, "MK4")
    assert settings["extrusion_width_mm"] == 0.45  # from the G-code's own header lines
    rep = analyze_gcode(bg, resolution=resolve_resolution()).report
    assert rep.model.format == "bgcode" and rep.layers == ref.layers
    if encoding == "MeatPack":
        # plain MeatPack drops every comment, the slicer's ;TYPE: markers with them: the skirt ring
        # stands apart on the bed (the rule for marker-less files), and inside is what the closed
        # runs of extrusion enclose
        assert "no feature markers: inside is what the closed runs of extrusion enclose" in rep.model.notes
        assert rep.empty.watertight is True
        assert rep.solid.bodies == ref.solid.bodies
        assert "skirt/brim/purge" in rep.model.notes[1] and " 0 skirt/brim/purge" not in rep.model.notes[1]
    else:
        assert rep.model.points == ref.model.points
        assert (rep.solid.bodies, rep.solid.holes, rep.empty.watertight) == (ref.solid.bodies, ref.solid.holes, True)
    assert all(r.passed for r in check_gcode(bg, profile=MK4)), hold_reasons(check_gcode(bg, profile=MK4))
    # the decoded G-code is libbgcode's own decoding, word for word (it re-inserts blanks)
    back = tmp_path / "back.gcode"
    fin, fout = pybgcode.open(str(bg), "rb"), pybgcode.open(str(back), "w")
    try:
        assert pybgcode.from_binary_to_ascii(fin, fout, True) == pybgcode.EResult.Success
    finally:
        pybgcode.close(fin)
        pybgcode.close(fout)
    from gatekeeper.gcode.bgcode import iter_gcode_bytes

    ours = b"".join(iter_gcode_bytes(bg)).replace(b" ", b"")
    theirs = back.read_bytes().replace(b" ", b"")
    assert len(ours) > 10_000 and ours in theirs


def test_same_printer_model_ignores_case_quotes_spaces_and_the_input_shaper_suffix():
    assert same_printer_model('"MK4"', "mk4is") and same_printer_model("MK3S ", "mk3s")
    assert same_printer_model("MINI IS", "MINI")
    assert not same_printer_model("MK4", "MK3S") and not same_printer_model("IS", "")


@pytest.mark.parametrize("printer_nozzle, same", [(0.4, True), (0.41, True), (0.42, False), (0.6, False)])
def test_the_printers_own_nozzle_is_checked_once_with_one_tolerance(tmp_path, printer_nozzle, same):
    """The printer's own answer (M862.1) beats the profile, in the one nozzle check of the judge."""
    from gatekeeper.printer.query import PrinterInfo

    path = _job(tmp_path, "n", nozzle_mm=0.4)
    info = PrinterInfo.model_validate({"nozzle_diameter_mm": printer_nozzle})
    verdict = judge_job(None, path, JudgeOptions(profile=MK4, printer_info=info)).report.verdict
    nozzle = [r for r in verdict.rules if r.name == "gcode.nozzle"]
    assert len(nozzle) == 1 and nozzle[0].passed is same
    assert (verdict.decision == "release") is same, verdict.reasons
    assert same or verdict.reasons == [nozzle[0].sentence]


def test_the_printers_own_model_beats_the_profiles(tmp_path):
    from gatekeeper.printer.query import PrinterInfo

    path = _job(tmp_path, "m")  # sliced for an MK4, and MK4 is the profile
    info = PrinterInfo.model_validate({"printer_model": "MINI"})
    verdict = judge_job(None, path, JudgeOptions(profile=MK4, printer_info=info)).report.verdict
    assert verdict.decision == "hold"
    (reason,) = verdict.reasons
    assert reason.startswith("sliced for a MK4") and reason.endswith("but the printer reports a MINI")
