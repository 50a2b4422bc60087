#!/usr/bin/env python3
"""Identification on seeded families of random plants, offline with the sensor model
(:mod:`pneumatic_cascade.bench.ident_family`): per seed and parameter the 95 % interval's
coverage and the median relative error, the tracking of the paper trajectory without, with the
identified model and with the plant's true values; over several seeds, the coverage of each seed
left out with the model-structure term recalibrated on the others.

    .venv/bin/python scripts/bench_ident_family.py [--seeds 1,2,3,4,5] [--plants 20]
        [--first 0] [--jobs 2] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pneumatic_cascade.bench import ident_family as fam  # noqa: E402
from pneumatic_cascade.ident.fit import STRUCTURE_CI95  # noqa: E402


def _one(args):
    plant, workdir = args
    return fam.run_plant(plant, Path(workdir), ROOT)


def _seeds(text: str):
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a comma-separated list of integers") from None
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: a seed appears twice")
    return seeds


def _print_plant(r) -> None:
    print(
        "plant %d/%2d  %s\n   peak without %.3f mm, with %.3f mm, true model %.3f mm "
        "(estimator at the configured mass %.3f mm)%s"
        % (r.plant.seed, r.plant.index, r.plant.label(), r.peak_without_m * 1e3,
           r.peak_with_m * 1e3, r.peak_true_m * 1e3, r.peak_true_est_default_m * 1e3,
           ("  ERROR " + r.error) if r.error else ""),
        flush=True,
    )  # fmt: skip
    for name, (v, c, t, _own) in r.estimates.items():
        out = abs(v - t) > c
        ratio = abs(v - t) / c if c > 0 else float("inf")
        flag = "   OUTSIDE (%.1f half-widths)" % ratio if out else ""
        print("     %-7s %.5g ± %.3g (true %.5g)%s" % (name, v, c, t, flag))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=_seeds, default=[1, 2, 3, 4, 5])
    ap.add_argument("--plants", type=int, default=20, help="plants per seed")
    ap.add_argument("--first", type=int, default=0, help="index of the first plant")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    by_seed, report = {}, {}
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(a.jobs) as pool:
        for seed in a.seeds:
            plants = fam.random_plants(a.plants, seed=seed, first=a.first)
            results = []
            for r in pool.map(_one, [(p, tmp) for p in plants]):
                results.append(r)
                _print_plant(r)
            by_seed[seed] = results
            summary = fam.summarise(results)
            print("seed %d:" % seed)
            print(fam.format_summary(summary))
            report[seed] = {"summary": summary, "plants": [r.to_json() for r in results]}
    q = fam.STRUCTURE_QUANTILE
    every = [r for rs in by_seed.values() for r in rs]
    print(
        "\nmodel-structure half-width the fits' own intervals lacked (%g quantile over all "
        "seeds; ident.fit.STRUCTURE_CI95 in brackets):" % q
    )
    for name, x in fam.structure_needed(every, q).items():
        kind, size = STRUCTURE_CI95[name]
        print("  %-7s %.4g%s  [%g]" % (name, x, " of the value" if kind == "rel" else "", size))
    held = {}
    if len(by_seed) > 1:
        held = fam.held_out_coverage(by_seed, q)
        print("\ncoverage of each seed left out, the structure term from the other seeds:")
        for name, h in held.items():
            per = "  ".join(
                "%d: %3.0f %% (%d)" % (s, 100 * c, n) for s, (c, n) in h["per_seed"].items()
            )
            share, n = h["pooled"]
            print("  %-7s pooled %5.1f %% of %3d   %s" % (name, 100 * share, n, per))
    if a.json:
        a.json.write_text(json.dumps({"seeds": report, "held_out": held}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
