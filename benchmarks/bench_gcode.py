"""Benchmark of the G-code path: lines parsed and analysed per second, against reading the file.

    python benchmarks/bench_gcode.py [--size-mb 20] [--repeat 3] [--gcode PATH ...] [--job NAME ...]
                                     [--keep] [--before REF | --before-src DIR] [--octoprint PYTHON]

The issue-13 figures in one command (whole processes only, a summary line per file):

    python benchmarks/bench_gcode.py --whole-only --repeat 3 --job nefertiti-0.2mm --job nefertiti-50mb \
        --before-src CCEAD3A_CHECKOUT --octoprint OCTOPRINT_VENV/bin/python

Generates a typical sliced G-code of about --size-mb MB (gatekeeper.gcode.synth: a ring with
two perimeters, 15 % style infill, solid top/bottom, PrusaSlicer markers and config block),
or takes --gcode (repeatable; the first is the one the rows below time), and prints, best
of --repeat, in one run on this machine:

- read: the file read in 4 MB chunks and thrown away (the I/O floor);
- line loop: a plain Python `for line in f` loop that does nothing with the lines (the
  baseline the issue names: "the limit is reading the file");
- naive parser: a plain Python per-line parser (split, float() per word), what G-code tools
  written in Python usually do, for scale;
- parse, positional scan: GcodeParser(word_scan="positions", chunk_bytes=4 MB), the earlier
  vectorised word scan (every word letter located in the whole chunk, numbers split into a
  list and converted) at the earlier chunk size, kept as the before figure (it shares the
  later modal-state code, so the earlier parser was a little slower still);
- gatekeeper parse: GcodeParser.blocks() (moves with positions, extrusion, features, layers),
  the paired-word scan (letters from a letters-only copy, all numbers of a chunk read by one
  numpy text-reader call);
- gatekeeper toolpaths: ToolpathSource.from_gcode (parse + spooling the extruding segments);
- gatekeeper analyse: judge_job end to end (settings, toolpaths, checks, topology, verdict);
- parse .bgcode: the same job written by Prusa's libbgcode (pybgcode, the test extra) with
  PrusaSlicer's defaults (heatshrink 12/4 + MeatPack with comments), parsed (decoded in pure
  Python), once.

Each row gives seconds, MB/s, lines/s and the ratio to the line loop measured in the same run;
the line loop and the two parse rows are timed in turn within each repeat (fair under load).

Then, for every file, whole processes timed in turn within each repeat (wall and CPU seconds,
peak RSS of the process), with the issue-13 targets:

- gatekeeper: ``python -m gatekeeper analyze -q FILE`` of this checkout;
- before: the same command run from ``git archive REF`` of this repository (--before, default
  ccead3a, the main the issue measured): this checkout may take at most 1.3x its time;
- OctoPrint: OctoPrint's own analysis as OctoPrint runs it for an upload
  (``python -m octoprint analysis gcode --throttle=0 FILE``: octoprint.util.gcodeInterpreter,
  dimensions and filament only), with the python of a venv holding OctoPrint (--octoprint,
  else $GATEKEEPER_BENCH_OCTOPRINT, else .cache/venv-octoprint/bin/python; OctoPrint's pins
  clash with ours, so never this venv): gatekeeper must be at least 1.5x faster;
- peak memory under 1 GiB for a file of 50 MB or more.

--job NAME (repeatable) names a real job of the benchmark: a corpus model sliced by
PrusaSlicer with stated options (JOBS below), sliced once into the slicer cache
(``$GATEKEEPER_SLICER_CACHE``/bench, else .cache/slicers/bench) and reused. Before timing,
each gatekeeper checkout is byte-compiled (as pip does on install): an environment with
PYTHONDONTWRITEBYTECODE set would otherwise recompile every module in every run.
"""

from __future__ import annotations

import argparse
import compileall
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["main", "make_gcode", "line_loop", "naive_parse", "whole_process"]

ROOT = Path(__file__).resolve().parents[1]
BEFORE_REF = "ccead3a"  # main when issue 13 measured 3.6 s (gatekeeper) against 7.4 s (OctoPrint)
TARGET_VS_BEFORE = 1.3  # at most this many times the before time
TARGET_VS_OCTOPRINT = 1.5  # at least this many times faster than OctoPrint's analysis
PEAK_LIMIT_BYTES = 1 << 30  # for a file of PEAK_FILE_BYTES or more
PEAK_FILE_BYTES = 50_000_000
# named real jobs: (model name, corpus file) fitted as tests/slicers fits it, and PrusaSlicer's options
JOBS = {
    # the "14 MB PrusaSlicer file (a large corpus model sliced at 0.2 mm)": 15.1 MB
    "nefertiti-0.2mm": (("nefertiti", "c3d__nefertiti.obj"), ["--layer-height", "0.2", "--nozzle-diameter", "0.4", "--scale", "155%"]),
    # the 50 MB file of the peak-memory target: 50.0 MB
    "nefertiti-50mb": (("nefertiti", "c3d__nefertiti.obj"), ["--layer-height", "0.05", "--first-layer-height", "0.2",
                                              "--nozzle-diameter", "0.4", "--scale", "150%"]),
}


def make_gcode(path: Path, size_mb: float) -> Path:
    """A synthetic PrusaSlicer-style G-code of about `size_mb` MB (one ring, many layers)."""
    from gatekeeper.gcode import synth

    outline = synth.ring(45.0, 20.0, centre=(125.0, 105.0))
    probe = synth.write_gcode(synth.SliceJob(outline, height_mm=2.0, infill_spacing_mm=1.0, solid_layers=2), path)
    per_layer = os.path.getsize(probe) / 10
    layers = max(10, int(size_mb * 1e6 / per_layer))
    job = synth.SliceJob(outline, height_mm=layers * 0.2, infill_spacing_mm=1.0, solid_layers=4)
    return synth.write_gcode(job, path)


def read_only(path: Path) -> int:
    n = 0
    with open(path, "rb") as fh:
        while True:
            data = fh.read(4 << 20)
            if not data:
                return n
            n += len(data)


def line_loop(path: Path) -> int:
    """The baseline: a plain Python line loop over the file."""
    n = 0
    with open(path, "rb") as fh:
        for _line in fh:
            n += 1
    return n


def naive_parse(path: Path) -> int:
    """A plain per-line Python parser of G0/G1 words (absolute XYZ, relative E), for scale."""
    x = y = z = 0.0
    extruded = 0.0
    moves = 0
    with open(path, "rb") as fh:
        for line in fh:
            code = line.split(b";", 1)[0].split()
            if not code or code[0] not in (b"G0", b"G1"):
                continue
            for word in code[1:]:
                letter, value = word[:1], float(word[1:])
                if letter == b"X":
                    x = value
                elif letter == b"Y":
                    y = value
                elif letter == b"Z":
                    z = value
                elif letter == b"E":
                    extruded += value
            moves += 1
    return moves


def _best(fn, repeat: int):
    best, result = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t)
    return best, result


def run_measured(cmd: list[str], cwd: Path | None = None) -> tuple[float, float, int, str]:
    """Run `cmd` to its end: (wall s, CPU s user+sys, peak RSS bytes, last output line).

    GNU time starts the command: a child forked from this (large) process would report this
    process's RSS as its own peak (Linux keeps the high-water mark across exec).
    """
    with tempfile.NamedTemporaryFile(prefix="bench-time-", suffix=".txt") as stats:
        t = time.perf_counter()
        done = subprocess.run(["/usr/bin/time", "-f", "%U %S %M", "-o", stats.name, *cmd], cwd=cwd,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        wall = time.perf_counter() - t
        user, system, peak_kib = Path(stats.name).read_text().split()[-3:]
    lines = done.stdout.decode(errors="replace").strip().splitlines()
    return wall, float(user) + float(system), int(peak_kib) * 1024, lines[-1] if lines else ""


def octoprint_python(given: str | None) -> Path | None:
    """The python of OctoPrint's own venv (--octoprint, $GATEKEEPER_BENCH_OCTOPRINT, .cache/venv-octoprint)."""
    for candidate in (given, os.environ.get("GATEKEEPER_BENCH_OCTOPRINT"), ROOT / ".cache/venv-octoprint/bin/python"):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    return None


def before_checkout(ref: str, into: Path) -> Path | None:
    """`ref` of this repository unpacked into `into` (git archive), or None when git cannot."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], capture_output=True)
    if archive.returncode != 0:
        print(f"(no before row: git archive {ref} failed: {archive.stderr.decode().strip()})")
        return None
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into


def job_gcode(name: str) -> Path:
    """The G-code of the named job (JOBS), sliced by prusa-slicer once and cached."""
    (model, model_file), options = JOBS[name]
    sys.path.insert(0, str(ROOT / "tests" / "slicers"))
    import slicing  # the test bed's corpus location, fit and cache (tests/slicers/slicing.py)

    out = slicing.CACHE / "bench" / f"{name}.gcode"
    if out.is_file():
        return out
    mesh = slicing.fitted_mesh(slicing.Model(model, f"corpus:{model_file}"))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".part.gcode")
    cmd = ["prusa-slicer", "--export-gcode", *options, str(mesh), "--output", str(tmp)]
    print(f"slicing {name}: {' '.join(cmd[:-3])} <fitted {model_file}>")
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    os.replace(tmp, out)
    return out


def loadavg() -> str:
    """The 1, 5 and 15 minute load averages (quoted with every figure: the machine is shared)."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def whole_process(paths: list[Path], repeat: int, before: Path | None, octoprint: Path | None, ref: str) -> None:
    """Time gatekeeper, gatekeeper at `ref` and OctoPrint's analysis as whole processes on each file."""
    analyze = [sys.executable, "-m", "gatekeeper", "analyze", "-q"]
    runners = [("gatekeeper", analyze, ROOT)]
    if before is not None:
        runners.append((f"before ({ref})", analyze, before))
    if octoprint is not None:
        runners.append(("OctoPrint", [str(octoprint), "-m", "octoprint", "analysis", "gcode", "--throttle=0"], None))
    for name, cmd, cwd in runners:
        if name != "OctoPrint":  # bytecode as an installed package has it (not counted in any run)
            compileall.compile_dir(str(Path(cwd) / "gatekeeper"), quiet=1)
        probe = "octoprint" if name == "OctoPrint" else "gatekeeper"
        where = subprocess.run([cmd[0], "-c", f"import {probe}; print({probe}.__version__, {probe}.__file__)"],
                               cwd=cwd, capture_output=True, text=True).stdout.strip()
        print(f"{name}: {where}")
    summary = []
    for path in paths:
        load_before = loadavg()
        best: dict[str, list] = {name: [float("inf"), float("inf"), 0, ""] for name, _, _ in runners}
        for _ in range(repeat):  # in turn within each repeat: a burst of load hits every runner alike
            for name, cmd, cwd in runners:
                wall, cpu_s, peak, last = run_measured(cmd + [str(Path(path).resolve())], cwd)
                row = best[name]
                row[0], row[1], row[2], row[3] = min(row[0], wall), min(row[1], cpu_s), max(row[2], peak), last
        size = os.path.getsize(path)
        load = f"load {load_before} before, {loadavg()} after"
        print(f"\n{Path(path).name} ({size / 1e6:.1f} MB), whole process, best of {repeat} ({load}):")
        print(f"{'':22s} {'wall s':>8s} {'CPU s':>8s} {'peak MiB':>9s}  last line")
        for name, (wall, cpu_s, peak, last) in best.items():
            print(f"{name:22s} {wall:8.2f} {cpu_s:8.2f} {peak / 2**20:9.0f}  {last[:70]}")
        now = best["gatekeeper"]
        row_ratios: dict[str, tuple[float, float, bool]] = {}
        for name, limit, label in ((f"before ({ref})", TARGET_VS_BEFORE, "of the before time"),
                                   ("OctoPrint", TARGET_VS_OCTOPRINT, "times faster than OctoPrint")):
            if name not in best:
                continue
            other = best[name]
            # the target is judged on wall time (what a user waits); CPU time is shown because other
            # users' load barely moves it
            slow, fast = (other, now) if name == "OctoPrint" else (now, other)
            wall_r, cpu_r = slow[0] / fast[0], slow[1] / fast[1]
            ok = wall_r >= limit if name == "OctoPrint" else wall_r <= limit
            print(f"  {wall_r:.2f}x wall, {cpu_r:.2f}x CPU {label} (target {limit}x): {'met' if ok else 'NOT met'}")
            row_ratios[name] = (wall_r, cpu_r, ok)
        if size >= PEAK_FILE_BYTES:
            print(f"  peak {now[2] / 2**20:.0f} MiB for {size / 1e6:.0f} MB (target under 1024 MiB): "
                  f"{'met' if now[2] < PEAK_LIMIT_BYTES else 'NOT met'}")
        summary.append((Path(path).name, size, best, row_ratios, load))
    print_summary(summary, ref)


def print_summary(rows: list, ref: str) -> None:
    """One line per file: the three wall / CPU times, the two ratios with their targets, peak, load."""
    print(f"\nsummary (wall / CPU s; ratios on wall, CPU in brackets; peak RSS of gatekeeper):")
    for name, size, best, ratios, load in rows:
        cells = [f"{name} {size / 1e6:.1f} MB", f"gatekeeper {best['gatekeeper'][0]:.2f} / {best['gatekeeper'][1]:.2f}"]
        for runner, label in ((f"before ({ref})", ref), ("OctoPrint", "OctoPrint")):
            if runner in best:
                wall_r, cpu_r, ok = ratios[runner]
                what = "of" if runner != "OctoPrint" else "faster than"
                limit = TARGET_VS_BEFORE if runner != "OctoPrint" else TARGET_VS_OCTOPRINT
                cells.append(f"{label} {best[runner][0]:.2f} / {best[runner][1]:.2f} -> {wall_r:.2f}x ({cpu_r:.2f}x) "
                             f"{what} {label}, target {limit}x {'met' if ok else 'NOT met'}")
        peak = best["gatekeeper"][2]
        cells.append(f"peak {peak / 2**20:.0f} MiB" + ("" if size < PEAK_FILE_BYTES else
                     f" (target < 1024 MiB {'met' if peak < PEAK_LIMIT_BYTES else 'NOT met'})"))
        cells.append(load)
        print(" | ".join(cells))


def in_process(path: Path, repeat: int) -> None:
    """The rows timed inside this process on `path` (read, line loop, parsers, toolpaths, analyse, .bgcode)."""
    from gatekeeper.gcode.parse import GcodeParser, read_settings
    from gatekeeper.gcode.source import ToolpathSource
    from gatekeeper.judge import JudgeOptions, judge_job

    size_mb = os.path.getsize(path) / 1e6
    read_only(path)  # warm the page cache: every row reads from memory, like the baseline
    lines = line_loop(path)
    settings = read_settings(path)

    def parse() -> int:
        parser = GcodeParser(path)
        return sum(len(b) for b in parser.blocks())

    def parse_positions() -> int:  # the earlier word scan and chunk size: the before figure
        return sum(len(b) for b in GcodeParser(path, word_scan="positions", chunk_bytes=4 << 20).blocks())

    def toolpaths():
        return ToolpathSource.from_gcode(path, xy_mm=settings.get("extrusion_width_mm") or 0.45,
                                         layer_height_mm=settings.get("layer_height_mm") or 0.2,
                                         extrusion_width_mm=settings.get("extrusion_width_mm"))

    def analyse():
        return judge_job(None, path, JudgeOptions())

    rows = [("read (4 MB chunks)", lambda: read_only(path)), ("line loop (baseline)", lambda: line_loop(path)),
            ("naive Python parser", lambda: naive_parse(path)),
            ("parse, positional scan", parse_positions), ("gatekeeper parse", parse),
            ("gatekeeper toolpaths", toolpaths), ("gatekeeper analyse", analyse)]
    print(f"file: {size_mb:.1f} MB, {lines:,} lines; best of {repeat}")
    print(f"{'':24s} {'seconds':>8s} {'MB/s':>8s} {'lines/s':>12s} {'x line loop':>12s}")
    base = None
    extra = {}
    # the rows compared with each other (the line loop, the before and the after parse) are timed
    # in turn within each repeat, so a burst of load on this shared machine hits them alike
    paired = ("line loop (baseline)", "parse, positional scan", "gatekeeper parse")
    timed: dict[str, tuple[float, object]] = {}
    cpu: dict[str, float] = {}  # process CPU seconds of the same runs: other users' load barely moves them
    for _ in range(repeat):
        for name, fn in rows:
            if name in paired:
                t, c = time.perf_counter(), time.process_time()
                result = fn()
                seconds, cpu_s = time.perf_counter() - t, time.process_time() - c
                if name not in timed or seconds < timed[name][0]:
                    timed[name] = (seconds, result)
                cpu[name] = min(cpu.get(name, cpu_s), cpu_s)
    for name, fn in rows:
        if name in timed:
            seconds, result = timed[name]
        else:
            seconds, result = _best(fn, repeat if name != "gatekeeper analyse" else max(1, repeat - 1))
        if name.startswith("line loop"):
            base = seconds
        extra[name] = result
        ratio = f"{seconds / base:10.1f}x" if base else ""
        print(f"{name:24s} {seconds:8.3f} {size_mb / seconds:8.1f} {lines / seconds:12,.0f} {ratio:>12s}")
    try:  # the same job as PrusaSlicer's binary G-code (libbgcode: heatshrink 12/4 + MeatPack with comments)
        import pybgcode
    except ImportError:
        pybgcode = None
        print("(pybgcode not installed: no .bgcode row; pip install -e '.[test]')")
    if pybgcode is not None:
        bg = Path(tempfile.mkdtemp(prefix="gatekeeper-bench-bgcode-")) / "typical.bgcode"
        fin, fout = pybgcode.open(str(path), "r"), pybgcode.open(str(bg), "wb")
        pybgcode.from_ascii_to_binary(fin, fout, pybgcode.get_config())
        pybgcode.close(fin)
        pybgcode.close(fout)

        def parse_bg() -> int:
            return sum(len(b) for b in GcodeParser(bg).blocks())

        seconds, _ = _best(parse_bg, 1)
        print(f"{'parse .bgcode':24s} {seconds:8.3f} {size_mb / seconds:8.1f} {lines / seconds:12,.0f} "
              f"{seconds / base:10.1f}x   ({os.path.getsize(bg) / 1e6:.1f} MB heatshrink+MeatPack, MB/s of text)")
        bg.unlink()
        bg.parent.rmdir()
    before, after = timed["parse, positional scan"][0], timed["gatekeeper parse"][0]
    print(f"parse: {before / after:.2f}x the speed of the positional scan ({before:.3f} s -> {after:.3f} s)")
    loop_cpu = cpu["line loop (baseline)"]
    print("CPU time, best of the same runs: " + ", ".join(f"{name} {cpu[name]:.3f} s ({cpu[name] / loop_cpu:.1f}x)" for name in paired))
    outcome = extra["gatekeeper analyse"]
    rep = outcome.report
    print(f"moves parsed: {extra['gatekeeper parse']:,}; analysis: {rep.layers} layers, "
          f"{rep.model.points:,} toolpath points, watertight {rep.empty.watertight}, verdict {rep.verdict.decision}")
    print(f"analysis split: load+parse {rep.timings_s.load:.2f} s, topology {rep.timings_s.analysis:.2f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size-mb", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--gcode", type=Path, action="append", default=None,
                    help="benchmark this file instead of a generated one (repeatable)")
    ap.add_argument("--job", action="append", default=None, choices=sorted(JOBS),
                    help="benchmark this named real job (sliced once from the corpus, cached; repeatable)")
    ap.add_argument("--keep", action="store_true", help="keep the generated file")
    ap.add_argument("--before", default=BEFORE_REF, help="git ref timed as the before (default %(default)s; '' for none)")
    ap.add_argument("--before-src", type=Path, default=None,
                    help="an unpacked checkout to time as the before instead of git archive of --before")
    ap.add_argument("--octoprint", default=None, help="python of a venv with OctoPrint installed")
    ap.add_argument("--no-whole", action="store_true", help="skip the whole-process comparison")
    ap.add_argument("--whole-only", action="store_true", help="only the whole-process comparison")
    args = ap.parse_args(argv)

    tmp = None
    if args.job:
        args.gcode = (args.gcode or []) + [job_gcode(name) for name in args.job]
    if args.gcode is None:
        tmp = tempfile.TemporaryDirectory(prefix="gatekeeper-bench-gcode-")
        t = time.perf_counter()
        path = make_gcode(Path(tmp.name) / "typical.gcode", args.size_mb)
        print(f"generated {path.name}: {os.path.getsize(path) / 1e6:.1f} MB in {time.perf_counter() - t:.1f} s")
    else:
        path = args.gcode[0]
    if not args.whole_only:
        in_process(path, args.repeat)
    if not args.no_whole:
        octoprint = octoprint_python(args.octoprint)
        if octoprint is None:
            print("(OctoPrint not found: no OctoPrint row; pass --octoprint or set GATEKEEPER_BENCH_OCTOPRINT)")
        with tempfile.TemporaryDirectory(prefix="gatekeeper-bench-before-") as src:
            before = args.before_src or (before_checkout(args.before, Path(src)) if args.before else None)
            whole_process(args.gcode or [path], args.repeat, before, octoprint, args.before)
    if args.keep and tmp is not None:
        kept = Path.cwd() / "typical.gcode"
        kept.write_bytes(path.read_bytes())
        print(f"kept {kept}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
