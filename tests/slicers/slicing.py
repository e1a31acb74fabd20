"""Reproducible slicing of the test bed's models with named configurations (tests/slicers/matrix.toml).

    python tests/slicers/slicing.py list                      # the model x configuration pairs
    python tests/slicers/slicing.py slice MODEL CONFIG        # slice one pair, print the G-code path
    python tests/slicers/slicing.py matrix [--config C] [--model M] [--analyze]
    python tests/slicers/slicing.py cura-settings [--write]   # the -s lists of tests/slicers/cura/

Sliced files are cached outside the repository's tracked files: ``$GATEKEEPER_SLICER_CACHE``,
else ``.cache/slicers`` in the clone, keyed by model + fit + configuration + slicer version.
Where things are found: the model corpus as the tests find it (tests/conftest.py), Cura's
resources beside ``$GATEKEEPER_CURA_DEFS`` (its definitions folder), in
``.cache/cura/usr/share/cura/resources`` (where .ci/run unpacks Debian's ``cura``) or in
``/usr/share/cura/resources``; PrusaSlicer's vendor
bundles in ``$GATEKEEPER_PRUSA_PROFILES`` or ``/usr/share/PrusaSlicer/profiles``.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from conftest import CORPUS  # noqa: E402  (one place says where the corpus is)
from cura_settings import CuraStack, setting_values  # noqa: E402
from prusa_presets import preset_ini  # noqa: E402

__all__ = ["Matrix", "Config", "Model", "load_matrix", "fitted_mesh", "slice_model", "analyze", "slicer_path",
           "slicer_version", "CACHE"]

MATRIX = HERE / "matrix.toml"
CACHE = Path(os.environ.get("GATEKEEPER_SLICER_CACHE", ROOT / ".cache" / "slicers"))
FIT_MM = (20.0, 100.0)  # a model's largest extent after fitting: tiny ones up, large ones down
EXECUTABLES = {"prusa-slicer": "prusa-slicer", "cura-engine": "CuraEngine", "slic3r": "slic3r"}
SLICE_TIMEOUT_S = 900
ANALYSIS_ONLY = ("profile", "supports")  # configuration fields that do not change the G-code
CACHE_FORMAT = 1  # bump when the way a file is made changes (the cache key includes it)


@dataclass(frozen=True)
class Config:
    """One slicer configuration of matrix.toml (`spec` holds its table as written)."""

    name: str
    slicer: str
    spec: dict = field(hash=False, compare=False)

    @property
    def profile(self) -> str | None:
        return self.spec.get("profile")

    @property
    def supports(self) -> bool:
        return bool(self.spec.get("supports"))


@dataclass(frozen=True)
class Model:
    """One model of matrix.toml: `source` is ``corpus:FILE`` or ``samples:FUNCTION``."""

    name: str
    source: str
    expect: str = "release"


@dataclass
class Matrix:
    configs: dict[str, Config]
    models: dict[str, Model]
    skips: dict[tuple[str, str], str]  # (model, config) -> reason
    ci: list[tuple[str, str]]
    excluded: dict[str, str]
    expects: dict[tuple[str, str], str] = field(default_factory=dict)  # (model, config) -> verdict ([[expect]])
    unsound: dict[tuple[str, str], tuple[float, float]] = field(default_factory=dict)  # skipped: mesh held at (layer, xy)

    def pairs(self) -> list[tuple[Model, Config]]:
        """Every (model, config) the matrix runs, in file order."""
        return [(m, c) for m in self.models.values() for c in self.configs.values()
                if self.skip_reason(m.name, c.name) is None]

    def skip_reason(self, model: str, config: str) -> str | None:
        return self.skips.get((model, config)) or self.skips.get(("*", config)) or self.skips.get((model, "*"))

    def expect(self, model: Model, config: Config) -> str:
        """The verdict the pair's G-code must get: an [[expect]] entry's, else the model's."""
        return self.expects.get((model.name, config.name), model.expect)


def load_matrix(path: Path = MATRIX) -> Matrix:
    """Read matrix.toml (see its comments for the fields)."""
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    configs = {name: Config(name, spec["slicer"], spec) for name, spec in doc["configs"].items()}
    models = {name: Model(name, spec["source"], spec.get("expect", "release")) for name, spec in doc["models"].items()}
    skips = {(s["model"], s["config"]): s["reason"] for s in doc.get("skip", [])}
    unsound = {(s["model"], s["config"]): tuple(s["mesh_held_at"]) for s in doc.get("skip", []) if "mesh_held_at" in s}
    expects = {(e["model"], e["config"]): e["verdict"] for e in doc.get("expect", [])}
    ci = [tuple(pair.split("/", 1)) for pair in doc.get("ci", [])]
    for model, config in ci:
        if model not in models or config not in configs:
            raise ValueError(f"{path}: ci pair {model}/{config} names an unknown model or configuration")
    for model, config in expects:
        if model not in models or config not in configs:
            raise ValueError(f"{path}: [[expect]] {model}/{config} names an unknown model or configuration")
    return Matrix(configs, models, skips, ci, dict(doc.get("excluded", {})), expects, unsound)


# ----------------------------------------------------------------------------------------- tools

def slicer_path(slicer: str) -> str | None:
    """The slicer's executable on PATH, or None."""
    return shutil.which(EXECUTABLES[slicer])


@functools.cache
def slicer_version(slicer: str) -> str:
    """The slicer's own version line (part of the cache key)."""
    exe = EXECUTABLES[slicer]
    cmd = {"prusa-slicer": [exe, "--help"], "cura-engine": [exe, "help"], "slic3r": [exe, "--version"]}[slicer]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    for line in (out.stdout + out.stderr).splitlines():
        if any(word in line for word in ("PrusaSlicer-", "version", "1.")) and "[trace]" not in line:
            return line.strip()
    return "unknown"


def cura_resources() -> Path | None:
    """Debian cura's ``share/cura/resources`` (definitions, extruders, variants, quality), or None."""
    defs = os.environ.get("GATEKEEPER_CURA_DEFS")  # .../resources/definitions, as .ci/run exports it
    for candidate in (defs and Path(defs).parent, ROOT / ".cache/cura/usr/share/cura/resources",
                      "/usr/share/cura/resources"):
        if candidate and (Path(candidate) / "definitions" / "fdmprinter.def.json").is_file():
            return Path(candidate)
    return None


def prusa_profiles() -> Path:
    return Path(os.environ.get("GATEKEEPER_PRUSA_PROFILES", "/usr/share/PrusaSlicer/profiles"))


def missing(config: Config) -> str | None:
    """Why `config` cannot be sliced here (slicer or files absent), or None."""
    if slicer_path(config.slicer) is None:
        return f"{EXECUTABLES[config.slicer]} is not installed (Debian package {config.slicer})"
    if config.slicer == "cura-engine" and cura_resources() is None:
        return "Cura's definitions are not unpacked (.ci/run: apt-get download cura && dpkg -x cura_*.deb .cache/cura)"
    if "bundle" in config.spec and not (prusa_profiles() / f"{config.spec['bundle']}.ini").is_file():
        return f"PrusaSlicer's {config.spec['bundle']} bundle is not in {prusa_profiles()}"
    return None


# ---------------------------------------------------------------------------------------- models

def _source_mesh(model: Model):
    """(vertices (v, 3) mm, faces (f, 3)) of the model as gatekeeper reads it, and its source bytes' hash."""
    kind, _, ident = model.source.partition(":")
    if kind == "corpus":
        from gatekeeper.models.load import load_model

        path = CORPUS / ident
        loaded = load_model(path)
        return loaded.vertices, loaded.faces, hashlib.sha256(path.read_bytes()).hexdigest()
    if kind == "samples":
        from gatekeeper import samples

        mesh = getattr(samples, ident)()
        digest = hashlib.sha256(mesh.vertices.tobytes() + mesh.faces.tobytes()).hexdigest()
        return mesh.vertices, mesh.faces, digest
    if kind == "defects":  # a defective mesh made in code (tests/slicers/defects.py)
        import defects

        mesh = getattr(defects, ident)()
        digest = hashlib.sha256(mesh.vertices.tobytes() + mesh.faces.tobytes()).hexdigest()
        return mesh.vertices, mesh.faces, digest
    raise ValueError(f"model {model.name}: unknown source {model.source!r}")


def fit_scale(extents) -> float:
    """The uniform scale that brings the largest extent (mm) into FIT_MM."""
    largest = float(max(extents))
    return FIT_MM[0] / largest if largest < FIT_MM[0] else FIT_MM[1] / largest if largest > FIT_MM[1] else 1.0


def fitted_mesh(model: Model) -> Path:
    """A binary STL of the model fitted to the beds: scaled, xy centred on 0, standing on z 0 (cached)."""
    import numpy as np
    import trimesh

    vertices, faces, digest = _source_mesh(model)
    out = CACHE / "models" / f"{model.name}-{digest[:12]}.stl"
    if out.is_file():
        return out
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    placed = (vertices - [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]) * fit_scale(hi - lo)
    mesh = trimesh.Trimesh(vertices=np.asarray(placed), faces=faces, process=False)
    _atomic_write(out, mesh.export(file_type="stl"))
    return out


def _atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------- slicing

def cura_settings_file(config: Config) -> Path:
    return HERE / "cura" / f"{config.name}.json"


def cura_stack(config: Config) -> CuraStack:
    """The setting stack a Cura user of `config` has (machine, nozzle, quality, own changes)."""
    spec = config.spec
    return CuraStack(cura_resources(), spec["machine"], quality=spec.get("quality", []),
                     variant=spec.get("variant"), user=spec.get("user", {}))


def _command(config: Config, mesh: Path, out: Path, work: Path) -> tuple[list[str], dict]:
    """The slicer command line (and environment additions) slicing `mesh` to `out`."""
    exe = slicer_path(config.slicer)
    if config.slicer == "prusa-slicer":
        args = list(config.spec.get("args", []))
        if "bundle" in config.spec:
            ini = work / "preset.ini"
            preset_ini(prusa_profiles() / f"{config.spec['bundle']}.ini", config.spec["printer"], ini)
            args = ["--load", str(ini)] + args
        return [exe, "--export-gcode", *args, str(mesh), "--output", str(out)], {}
    if config.slicer == "slic3r":
        return [exe, "--no-gui", *config.spec.get("args", []), str(mesh), "--output", str(out)], {}
    resources = cura_resources()
    values = json.loads(cura_settings_file(config).read_text(encoding="utf-8"))
    settings = [arg for key, text in values.items() for arg in ("-s", f"{key}={text}")]
    cmd = [exe, "slice", "-v", "-j", str(resources / "definitions" / f"{config.spec['machine']}.def.json"),
           *settings, "-e0", *settings, "-l", str(mesh), "-o", str(out)]
    return cmd, {"CURA_ENGINE_SEARCH_PATH": f"{resources / 'definitions'}:{resources / 'extruders'}"}


def _cura_header(out: Path, stderr: str) -> None:
    """Put the header CuraEngine prints after slicing in place of its placeholder, as Cura saves it."""
    if "Gcode header after slicing:" not in stderr:
        return
    header = stderr.split("Gcode header after slicing:\n", 1)[1].split("End of gcode header.", 1)[0]
    text = out.read_text(encoding="utf-8", errors="surrogateescape")
    start, end = text.find(";FLAVOR:"), text.find(";Generated with")
    if 0 <= start < end:
        out.write_text(text[:start] + header.rstrip("\n") + "\n\n" + text[end:], encoding="utf-8", errors="surrogateescape")


def cache_key(model: Model, config: Config, mesh: Path) -> str:
    extra = cura_settings_file(config).read_text(encoding="utf-8") if config.slicer == "cura-engine" else ""
    if "bundle" in config.spec:
        extra = hashlib.sha256((prusa_profiles() / f"{config.spec['bundle']}.ini").read_bytes()).hexdigest()
    slicing_spec = {k: v for k, v in config.spec.items() if k not in ANALYSIS_ONLY}
    blob = json.dumps([CACHE_FORMAT, mesh.name, slicing_spec, extra, slicer_version(config.slicer)], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def slice_model(model: Model, config: Config) -> Path:
    """The G-code of `model` sliced with `config` (from the cache when already made).

    Raises RuntimeError with the slicer's last output lines when it fails.
    """
    mesh = fitted_mesh(model)
    out = CACHE / "gcode" / config.name / f"{model.name}-{cache_key(model, config, mesh)}.gcode"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="slicing-", dir=out.parent) as work:
        tmp = Path(work) / out.name
        cmd, env = _command(config, mesh, tmp, Path(work))
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=SLICE_TIMEOUT_S,
                              env={**os.environ, **env})
        if done.returncode != 0 or not tmp.is_file():
            tail = "\n".join((done.stdout + done.stderr).splitlines()[-8:])
            raise RuntimeError(f"{config.slicer} failed on {model.name} ({config.name}), exit {done.returncode}:\n{tail}")
        if config.slicer == "cura-engine":
            _cura_header(tmp, done.stderr)
        os.replace(tmp, out)
    return out


# -------------------------------------------------------------------------------------- analysis

@dataclass(frozen=True)
class Verdict:
    decision: str  # "release", "warn", "hold" (or "error" when the command failed)
    line: str  # gatekeeper's verdict line, with the reasons


def analyze(path: Path, *, profile: str | None = None, supports: bool = False,
            resolution: tuple[float, float] | None = None) -> Verdict:
    """``gatekeeper analyze -q`` on `path` (G-code or mesh): its decision and verdict line."""
    cmd = [sys.executable, "-P", "-m", "gatekeeper", "analyze", "-q", str(path)]  # -P: the venv's gatekeeper, not the cwd's
    if profile:
        cmd += ["--profile", profile]
    if supports:
        cmd.append("--supports")
    if resolution:
        cmd += ["--layer-height", str(resolution[0]), "--xy-resolution", str(resolution[1])]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=SLICE_TIMEOUT_S)
    line = (done.stdout.strip().splitlines() or [""])[-1]
    word = line.split(":", 1)[0].strip().lower()
    decision = word if word in ("release", "warn", "hold") else "error"
    return Verdict(decision, line if decision != "error" else (done.stdout + done.stderr).strip()[-2000:])


# ------------------------------------------------------------------------------------------- CLI

def _cmd_cura_settings(matrix: Matrix, write: bool) -> int:
    stale = 0
    for config in matrix.configs.values():
        if config.slicer != "cura-engine":
            continue
        text = json.dumps(setting_values(cura_stack(config)), indent=0, sort_keys=True) + "\n"
        path = cura_settings_file(config)
        same = path.is_file() and path.read_text(encoding="utf-8") == text
        if write and not same:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
        print(f"{path.relative_to(ROOT)}: {'up to date' if same else 'written' if write else 'differs'}")
        stale += not same and not write
    return 1 if stale else 0


def _cmd_matrix(matrix: Matrix, configs: list[str], models: list[str], run_analysis: bool,
                findings: Path | None) -> int:
    results = []  # (model, config, G-code path, Verdict)
    for model, config in matrix.pairs():
        if (configs and config.name not in configs) or (models and model.name not in models):
            continue
        if missing(config):
            print(f"skip {model.name}/{config.name}: {missing(config)}", flush=True)
            continue
        try:
            path = slice_model(model, config)
        except RuntimeError as exc:
            results.append((model, config, None, Verdict("error", str(exc))))
            print(f"FAILED {model.name}/{config.name}: {exc}", flush=True)
            continue
        if not run_analysis:
            print(f"{model.name}/{config.name}: {path}", flush=True)
            continue
        verdict = analyze(path, profile=config.profile, supports=config.supports)
        results.append((model, config, path, verdict))
        ok = verdict.decision == matrix.expect(model, config)
        print(f"{'ok  ' if ok else 'FAIL'} {model.name}/{config.name} ({path.name}): {verdict.line}", flush=True)
    wrong = [r for r in results if r[3].decision != matrix.expect(r[0], r[1])]
    if run_analysis:
        counts = {d: sum(r[3].decision == d for r in results) for d in ("release", "warn", "hold", "error")}
        print(f"counts: {len(results)} pairs: " + ", ".join(f"{k} {v}" for k, v in counts.items())
              + f"; not as expected {len(wrong)}")
    if findings is not None:
        findings.write_text(_findings_markdown(matrix, results, wrong), encoding="utf-8")
    return 1 if wrong else 0


def _findings_markdown(matrix: Matrix, results: list, wrong: list) -> str:
    """The pairs whose verdict is not the expected one, by configuration, with the reasons."""
    sound = [r for r in results if matrix.expect(r[0], r[1]) == "release"]
    defects = [r for r in results if matrix.expect(r[0], r[1]) != "release"]
    lines = [f"{len(results)} pairs judged; {len(wrong)} not as expected "
             f"({sum(r[3].decision != 'release' for r in sound)} false holds of {len(sound)} sound pairs, "
             f"{sum(r[3].decision == 'release' for r in defects)} missed defects of {len(defects)})", ""]
    by_config: dict[str, list] = {}
    for model, config, path, verdict in results:
        entry = by_config.setdefault(config.name, [0, 0, 0, 0])
        expect = matrix.expect(model, config)
        entry[0] += 1
        entry[1] += verdict.decision == expect
        entry[2] += expect == "release" and verdict.decision != "release"
        entry[3] += expect != "release" and verdict.decision == "release"
    lines += ["| configuration | pairs | as expected | false holds | missed defects |", "|---|---|---|---|---|"]
    lines += [f"| {name} | {n} | {ok} | {fh} | {md} |" for name, (n, ok, fh, md) in by_config.items()] + [""]
    for model, config, path, verdict in wrong:
        reason = verdict.line.split(" - ", 1)[-1] if verdict.decision != "error" else verdict.line
        lines.append(f"- **{model.name} / {config.name}** (expected {matrix.expect(model, config)}, got "
                     f"{verdict.decision}): `{path}`: {reason}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="print the model x configuration pairs")
    one = sub.add_parser("slice", help="slice one model with one configuration")
    one.add_argument("model")
    one.add_argument("config")
    every = sub.add_parser("matrix", help="slice (and with --analyze judge) every pair")
    every.add_argument("--config", action="append", default=[])
    every.add_argument("--model", action="append", default=[])
    every.add_argument("--analyze", action="store_true", help="run gatekeeper analyze on each G-code")
    every.add_argument("--findings", type=Path, default=None, help="write the unexpected verdicts as markdown")
    cura = sub.add_parser("cura-settings", help="check (or --write) tests/slicers/cura/*.json")
    cura.add_argument("--write", action="store_true")
    args = ap.parse_args(argv)
    matrix = load_matrix()
    if args.command == "list":
        for model, config in matrix.pairs():
            print(f"{model.name}/{config.name}{'  (ci)' if (model.name, config.name) in matrix.ci else ''}")
        return 0
    if args.command == "slice":
        print(slice_model(matrix.models[args.model], matrix.configs[args.config]))
        return 0
    if args.command == "cura-settings":
        return _cmd_cura_settings(matrix, args.write)
    return _cmd_matrix(matrix, args.config, args.model, args.analyze or args.findings is not None, args.findings)


if __name__ == "__main__":
    sys.exit(main())
