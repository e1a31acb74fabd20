"""Compare the JSON reports of two gatekeeper trees on the corpus and the code-made samples.

Used to prove that a refactoring leaves the verdicts and figures alone. For every file in the
corpus folder (every file but manifest.csv, readable or not) and every sample of
gatekeeper/samples.py it records, under one tree:

- ``cli``: what ``gatekeeper analyze FILE --json -q`` prints and its exit code (or the error
  line it writes when it cannot judge the file);
- ``daemon``: the daemon's ``judge`` of the same file as a job (decision, reasons, warnings and
  the JSON report it writes).

A G-code job is recorded twice more, as for a Prusa MK4 whose firmware reports another
nozzle (`PRINTER_VARIANT`). Then it compares two such runs, ignoring timings, versions and paths.

    # a reference run of main at the branch point, from an unpacked copy of that commit
    git archive ccead3a | tar -x -C /tmp/base
    python tools/compare_reports.py make-extra /tmp/extra   # real prusa-slicer G-code
    python tools/compare_reports.py collect --tree /tmp/base --extra /tmp/extra --out /tmp/before.json
    python tools/compare_reports.py collect --tree . --extra /tmp/extra --out /tmp/after.json
    python tools/compare_reports.py diff /tmp/before.json /tmp/after.json

``collect`` runs the tree's code in a child interpreter (the tree first on sys.path), so the
two runs never share imported modules. ``--layer-height`` / ``--xy-resolution`` judge every file
at that resolution (CLI flags and the daemon's CLI resolution alike); ``--dragon PATH`` adds the
Stanford dragon, y up and scaled to 100 mm as the paper has it (and its vertices alone,
``--points-only``, through the CLI). Exit code of ``diff``: 0 when nothing differs, 1 otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CORPUS = REPO.parent / "shared" / "data" / "corpus"
SKIP = {"manifest.csv"}
IGNORED_KEYS = {"timings_s", "gatekeeper_version", "seconds", "analysis_s"}


# --------------------------------------------------------------------------- collect (child side)


# A G-code job is judged a second time as if for a Prusa MK4 whose firmware reports a 0.6 mm
# nozzle and printer model MK4: the printer checks and the printer/profile precedence then run.
PRINTER_VARIANT = {"profile": "prusa-mk4", "printer_info": {"printer_model": "MK4", "nozzle_diameter_mm": 0.6,
                                                           "build_volume_mm": [250.0, 210.0, 220.0]}}


def _inputs(folders: dict[str, Path], samples_dir: Path) -> list[tuple[str, Path]]:
    from gatekeeper.samples import write_samples

    files = []
    for label, folder in folders.items():
        if folder.is_dir():
            files += [(f"{label}/{p.name}", p) for p in sorted(folder.iterdir()) if p.is_file() and p.name not in SKIP]
    written = write_samples(samples_dir, with_gcode=True)
    files += [("samples/" + Path(p).name, Path(p)) for _, p in sorted(written.items())]
    return files


def _cli(path: Path, *options: str) -> dict:
    from gatekeeper.cli import main

    # stdout with bytes underneath, as a terminal's or a pipe's: the CLI streams its JSON there
    out, err = io.TextIOWrapper(io.BytesIO(), encoding="utf-8"), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(["analyze", str(path), "--json", "-q", *options])
        except SystemExit as exc:  # argparse
            code = exc.code
    out.flush()
    text = out.buffer.getvalue().decode("utf-8")
    try:
        report = json.loads(text) if text.strip() else None
    except json.JSONDecodeError:
        report = text
    return {"exit": code, "report": report, "error": err.getvalue().strip().splitlines()[-1:] if code == 2 else []}


def _daemon(path: Path, job: int, reports: Path, **options) -> dict:
    from gatekeeper.analysis import GCODE_SUFFIXES
    from gatekeeper.daemon.worker import JudgeRequest, judge

    is_gcode = path.suffix.lower() in GCODE_SUFFIXES
    prefix = reports / f"job{job}"
    request = JudgeRequest(job_id=job, name=path.name, model_path=None if is_gcode else str(path),
                           gcode_path=str(path) if is_gcode else None, reports_prefix=str(prefix),
                           reports=["json"], **options)
    result = judge(request)
    written = Path(result.reports["json"]) if "json" in result.reports else None
    return {"decision": result.decision, "reasons": result.reasons, "warnings": result.warnings,
            "resolution": result.resolution, "summary": result.summary,
            "report": json.loads(written.read_text()) if written is not None else None}


# --layer-height / --xy-resolution / --dragon of this run: (CLI flags, JudgeRequest fields) per input
_RESOLUTION: tuple[list[str], dict] = ([], {})
_DRAGON_OPTIONS = (["--up", "y", "--scale-to-height", "100"], {"up": "y", "scale_to_height_mm": 100.0})


def _collect(out: Path, corpus: Path, extra: Path | None, dragon: Path | None = None) -> None:
    from gatekeeper.analysis import GCODE_SUFFIXES

    folders = {"corpus": corpus, **({"extra": extra} if extra is not None else {})}
    with tempfile.TemporaryDirectory(prefix="gk-compare-") as tmp:
        samples, reports = Path(tmp) / "samples", Path(tmp) / "reports"
        samples.mkdir()
        reports.mkdir()
        records = {}
        job = 0
        inputs = [(name, path, ([], {})) for name, path in _inputs(folders, samples)]
        if dragon is not None:
            inputs.append((f"dragon/{dragon.name}", dragon, _DRAGON_OPTIONS))
        flags, fields = _RESOLUTION
        for name, path, (model_flags, model_fields) in inputs:
            job += 1
            records[name] = {"cli": _cli(path, *flags, *model_flags),
                             "daemon": _daemon(path, job, reports, **fields, **model_fields)}
            if path.suffix.lower() in GCODE_SUFFIXES:
                job += 1
                records[name + "@prusa-mk4"] = {"cli": _cli(path, "--profile", PRINTER_VARIANT["profile"], *flags),
                                                "daemon": _daemon(path, job, reports, **PRINTER_VARIANT, **fields)}
            if name.startswith("dragon/"):  # and its raw vertices, as the paper's dragon (the CLI only)
                records[name + "@points-only"] = {"cli": _cli(path, *flags, *model_flags, "--points-only")}
            print(f"{name}: cli exit {records[name]['cli']['exit']}, daemon {records[name]['daemon']['decision']}",
                  file=sys.stderr, flush=True)
        folders = {str(folder): f"<{label}>" for label, folder in folders.items()}
        if dragon is not None:
            folders[str(dragon.parent)] = "<dragon>"
        import gatekeeper

        tree = Path(gatekeeper.__file__).resolve().parents[1]
        places = {**folders, str(samples): "<samples>", str(reports): "<reports>", str(tree): "<tree>"}
        out.write_text(json.dumps(_normalise(records, places), indent=1, sort_keys=True))


# --------------------------------------------------------------------------- real slicer G-code


def make_extra(folder: Path) -> None:
    """Slice a few samples and corpus models with prusa-slicer into `folder` (the `--extra` inputs).

    good.stl for an MK4 (its printer_model line set to MK4IS), the leaky box for a 0.6 mm nozzle,
    the island block with supports, and the corpus torus, all with prusa-slicer's defaults otherwise.
    """
    import shutil

    from gatekeeper.samples import good_bracket, island_block, leaky_box

    slicer = shutil.which("prusa-slicer")
    if slicer is None:
        raise SystemExit("prusa-slicer is not installed")
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="gk-models-") as tmp:
        models = {"good": good_bracket(), "leaky": leaky_box(), "island": island_block()}
        for name, mesh in models.items():
            mesh.export(Path(tmp) / f"{name}.stl")
        jobs = [("prusa-good.gcode", Path(tmp) / "good.stl", ["--nozzle-diameter", "0.4"]),
                ("prusa-leaky-n06.gcode", Path(tmp) / "leaky.stl", ["--nozzle-diameter", "0.6"]),
                ("prusa-island-supports.gcode", Path(tmp) / "island.stl", ["--support-material"]),
                ("prusa-trimesh__torus.gcode", DEFAULT_CORPUS / "trimesh__torus.STL", [])]
        for out, model, options in jobs:
            subprocess.run([slicer, "--export-gcode", str(model), *options, "--output", str(folder / out)],
                           check=True, capture_output=True)
    good = folder / "prusa-good.gcode"
    good.write_text(good.read_text().replace("; printer_model = \n", "; printer_model = MK4IS\n"))


# --------------------------------------------------------------------------- normalise and diff


def _normalise(value, places: dict[str, str]):
    if isinstance(value, dict):
        return {k: _normalise(v, places) for k, v in value.items() if k not in IGNORED_KEYS}
    if isinstance(value, list):
        return [_normalise(v, places) for v in value]
    if isinstance(value, str):
        for place, name in sorted(places.items(), key=lambda kv: -len(kv[0])):
            value = value.replace(place, name)
        return value
    return value


def _differences(a, b, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            if key not in a:
                out.append(f"{where}.{key}: only after: {_short(b[key])}")
            elif key not in b:
                out.append(f"{where}.{key}: only before: {_short(a[key])}")
            else:
                out += _differences(a[key], b[key], f"{where}.{key}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{where}[{i}]")]
    if a != b:
        return [f"{where}: {_short(a)} -> {_short(b)}"]
    return []


def _short(value) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= 300 else text[:297] + "..."


def diff(before: Path, after: Path) -> int:
    a, b = json.loads(before.read_text()), json.loads(after.read_text())
    differing = 0
    for name in sorted(set(a) | set(b)):
        found = _differences(a.get(name), b.get(name))
        if found:
            differing += 1
            print(f"== {name}")
            for line in found:
                print("   " + line)
    print(f"{len(set(a) | set(b))} files compared ({len(a)} before, {len(b)} after); {differing} differ")
    return 1 if differing else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    collect = sub.add_parser("collect", help="write the normalised reports of one tree")
    collect.add_argument("--tree", type=Path, default=REPO, help="source tree to run (default: this one)")
    collect.add_argument("--corpus", type=Path, default=DEFAULT_CORPUS)
    collect.add_argument("--extra", type=Path, help="a folder of further inputs (e.g. real slicer G-code)")
    collect.add_argument("--out", type=Path, required=True)
    child = sub.add_parser("_child")
    child.add_argument("--corpus", type=Path, required=True)
    child.add_argument("--extra", type=Path)
    child.add_argument("--out", type=Path, required=True)
    for command in (collect, child):
        command.add_argument("--dragon", type=Path, help="also the Stanford dragon (y up, 100 mm high)")
        command.add_argument("--layer-height", type=float, help="judge every file at this layer height (mm)")
        command.add_argument("--xy-resolution", type=float, help="and this xy cell (mm)")
    slice_ = sub.add_parser("make-extra", help="slice the --extra inputs with prusa-slicer")
    slice_.add_argument("folder", type=Path)
    compare = sub.add_parser("diff", help="compare two collected runs")
    compare.add_argument("before", type=Path)
    compare.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    if args.command == "diff":
        return diff(args.before, args.after)
    if args.command == "make-extra":
        make_extra(args.folder)
        return 0
    if args.command == "_child":
        resolution = {"layer_height_mm": args.layer_height, "xy_mm": args.xy_resolution}
        _RESOLUTION[0].extend(f for key, flag in (("layer_height_mm", "--layer-height"), ("xy_mm", "--xy-resolution"))
                              if resolution[key] is not None for f in (flag, str(resolution[key])))
        if any(v is not None for v in resolution.values()):
            _RESOLUTION[1]["cli_resolution"] = {k: v for k, v in resolution.items() if v is not None}
        _collect(args.out, args.corpus, args.extra, args.dragon)
        return 0
    env = {k: v for k, v in os.environ.items() if not k.startswith("GATEKEEPER_")}
    env["PYTHONPATH"] = str(args.tree.resolve())
    extra = ["--extra", str(args.extra.resolve())] if args.extra is not None else []
    extra += ["--dragon", str(args.dragon.resolve())] if args.dragon is not None else []
    extra += [f for flag, value in (("--layer-height", args.layer_height), ("--xy-resolution", args.xy_resolution))
              if value is not None for f in (flag, str(value))]
    return subprocess.call([sys.executable, str(Path(__file__).resolve()), "_child", "--corpus",
                            str(args.corpus.resolve()), "--out", str(args.out.resolve()), *extra],
                           env=env, cwd=tempfile.gettempdir())


if __name__ == "__main__":
    sys.exit(main())
