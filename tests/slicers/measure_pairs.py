"""Measure the footprint overlap of real pairs: each matrix model against its own G-code and
against the other models' G-codes of the same configuration (docs/pairs.md quotes the output).

    python tests/slicers/measure_pairs.py [--config C ...] [--others N]
    python tests/slicers/measure_pairs.py --timing       # CPU of a pair against its G-code alone

For each pair it prints the copies found, their turn, scale, the median and lowest per-layer
intersection over union, and the share of layers at or above each of THRESHOLDS; then, per
threshold, the lowest share among matched pairs and the highest among mismatched ones.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import slicing  # noqa: E402

THRESHOLDS = (0.5, 0.7, 0.8, 0.9, 0.95)
TWINS = {"20mmbox-crlf": "20mmbox", "20mmbox-cr": "20mmbox"}  # one box in two line-ending encodings


def _share(iou: list[float], t: float) -> float:
    return sum(v >= t for v in iou) / len(iou) if iou else 0.0


def _worst(cross) -> dict:
    """Per threshold, the lowest share of layers over the copies (0 when nothing was aligned)."""
    return {t: min((_share(c.iou, t) for c in cross.copies), default=0.0) for t in THRESHOLDS}


def main(argv=None) -> int:
    from gatekeeper.analysis import analyze_file
    from gatekeeper.crosscheck import cross_check
    from gatekeeper.judge import JudgeOptions, judge_job

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", action="append", default=[])
    ap.add_argument("--others", type=int, default=99, help="mismatched G-codes per model (default all)")
    ap.add_argument("--timing", action="store_true", help="CPU seconds of a pair vs its G-code alone, best of 3")
    args = ap.parse_args(argv)
    matrix = slicing.load_matrix()
    if args.timing:
        return _timing(matrix, judge_job, JudgeOptions)
    configs = args.config or list(matrix.configs)
    matched, mismatched = [], []
    for name in configs:
        config = matrix.configs[name]
        if slicing.missing(config):
            print(f"skip {name}: {slicing.missing(config)}")
            continue
        gcodes = {}
        for model, cfg in matrix.pairs():
            if cfg.name == name:
                gcodes[model.name] = judge_job(None, slicing.slice_model(model, cfg), JudgeOptions())
        for mname, gout in gcodes.items():
            mesh = slicing.fitted_mesh(matrix.models[mname])
            mout = analyze_file(mesh, resolution=gout.report.resolution)
            others = [o for o in gcodes if TWINS.get(o, o) != TWINS.get(mname, mname)][: args.others]
            for gname in [mname] + others:
                cross = cross_check(mout, gcodes[gname])
                worst = _worst(cross)
                ious = [v for c in cross.copies for v in c.iou]
                kind = "same " if gname == mname else "other"
                (matched if gname == mname else mismatched).append(worst)
                copies = ", ".join(f"{c.turn_deg}deg x{c.scale:.3g}" for c in cross.copies)
                print(f"{kind} {name:22s} model {mname:15s} G-code {gname:15s} copies {len(cross.copies)} ({copies}) "
                      f"median {statistics.median(ious) if ious else 0:.3f} lowest {min(ious, default=0):.3f} "
                      + " ".join(f">={t}: {worst[t]:.2f}" for t in THRESHOLDS), flush=True)
    for t in THRESHOLDS:
        lo = min((w[t] for w in matched), default=float("nan"))
        hi = max((w[t] for w in mismatched), default=float("nan"))
        print(f"IoU >= {t}: matched pairs' lowest share of layers {lo:.2f} ({len(matched)} pairs); "
              f"mismatched pairs' highest {hi:.2f} ({len(mismatched)} pairs)")
    return 0


def _timing(matrix, judge_job, options) -> int:
    """This process's CPU seconds judging three models' PrusaSlicer G-code alone and as a pair."""
    import time

    for name in ("bracket", "testmodel", "skull"):
        mesh = slicing.fitted_mesh(matrix.models[name])
        gcode = slicing.slice_model(matrix.models[name], matrix.configs["prusa-defaults"])
        judge_job(None, gcode, options())  # warm: imports, caches
        for label, job in (("G-code alone", (None, gcode)), ("pair", (mesh, gcode))):
            spent = []
            for _ in range(3):
                start = time.process_time()
                judge_job(*job, options())
                spent.append(time.process_time() - start)
            print(f"{name:10s} {label:12s} CPU {min(spent):.2f} s (best of 3)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
