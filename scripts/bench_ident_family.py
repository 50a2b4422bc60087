#!/usr/bin/env python3
"""Identification on a seeded family of random plants, offline with the sensor model
(:mod:`pneumatic_cascade.bench.ident_family`): per parameter the 95 % interval's coverage and
the median relative error, and the tracking of the paper trajectory without and with the
identified model.

    .venv/bin/python scripts/bench_ident_family.py [--plants 20] [--seed 1] [--first 0]
        [--jobs 2] [--json PATH]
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


def _one(args):
    plant, workdir = args
    return fam.run_plant(plant, Path(workdir), ROOT)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plants", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    plants = fam.random_plants(a.plants, seed=a.seed, first=a.first)
    results = []
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(a.jobs) as pool:
        for r in pool.map(_one, [(p, tmp) for p in plants]):
            results.append(r)
            print(
                "plant %2d  %s\n   peak without %.3f mm, with %.3f mm, true model %.3f mm "
                "(estimator at the configured mass %.3f mm)%s"
                % (r.plant.index, r.plant.label(), r.peak_without_m * 1e3, r.peak_with_m * 1e3,
                   r.peak_true_m * 1e3, r.peak_true_est_default_m * 1e3,
                   ("  ERROR " + r.error) if r.error else ""),
                flush=True,
            )  # fmt: skip
            for name, (v, c, t) in r.estimates.items():
                flag = (
                    ""
                    if abs(v - t) <= c
                    else "   OUTSIDE (%.1f half-widths)"
                    % (abs(v - t) / c if c > 0 else float("inf"))
                )
                print("     %-7s %.5g ± %.3g (true %.5g)%s" % (name, v, c, t, flag))
    summary = fam.summarise(results)
    print(fam.format_summary(summary))
    if a.json:
        a.json.write_text(json.dumps(
            {"summary": summary, "plants": [r.to_json() for r in results]}, indent=1
        ))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
