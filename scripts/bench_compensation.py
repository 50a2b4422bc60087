#!/usr/bin/env python3
"""Tracking through ROS with and without compensation: the paper scenario per payload mass.

For each variant (a label and the params files / overrides it adds to the ROS default files) and
each mass, one ``pneumatic-cascade up --no-composed`` run (four processes over DDS, localhost
only) of ``--duration`` s, then the bag's figures over the standard window (``analyze``): peak and
RMS |y - y_d|, valve saturated and sign flips [% of ticks]; beside them the offline closed loop
(``simulate``) with the same files. Runs alternate variant by variant within each mass, so a
drift of the machine's speed spreads over all variants alike.

    .venv/bin/python scripts/bench_compensation.py [--masses 0.3,1,3,10,30] [--duration 10]
        [--variant LABEL=FILE[,FILE...][;KEY=VALUE...]] ... [--repeats N] [--json PATH]

Default variants: ``robust`` (the ROS default without the model section), ``paper`` (the paper's
gains, controller_paper.yaml), ``compensated`` (the ROS default plus the identified axis,
``--identified`` FILE, by default identified from the valve, stribeck and presliding experiments
run first through ROS; with ``--identify-payload`` also the payload identified per mass from the
first variant's run) and, with ``--true-model``, the same compensation given the plant's true
friction, valve and mass. ``--extra``: the compensated model with the kinematic prediction and
on-receive actuation, and with the tuned gains.

    .venv/bin/python scripts/bench_compensation.py --identify-payload --true-model --extra
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pneumatic_cascade.analysis.figures import compute_metrics  # noqa: E402
from pneumatic_cascade.analysis.reading import load_run  # noqa: E402
from pneumatic_cascade.bench.ident_family import true_model  # noqa: E402
from pneumatic_cascade.core.config import load_config, ros_default_paths  # noqa: E402
from pneumatic_cascade.core.simulation import simulate  # noqa: E402


def identify_axis(tmp: Path, domain: int) -> Path:
    """The axis' identification as a user makes it: the valve, stribeck and presliding
    experiments through ROS (four processes), then ``identify`` on their bags."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    bags = []
    for name in ("valve", "stribeck", "presliding"):
        bag = tmp / f"experiment_{name}"
        argv = [sys.executable, "-m", "pneumatic_cascade.cli", "experiment", name]
        argv += ["--no-composed", "--quiet", "--bag", str(bag), "--domain-id", str(domain)]
        rc = subprocess.run(argv, env=env, cwd=ROOT, capture_output=True, text=True).returncode
        print(f"experiment {name}: exit {rc}", flush=True)
        bags.append(str(bag))
    out = tmp / "identified.yaml"
    argv = [sys.executable, "-m", "pneumatic_cascade.cli", "identify", *bags, "--out", str(out)]
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    print(r.stdout, flush=True)
    if r.returncode != 0:
        raise SystemExit(f"identify failed: {r.stderr.strip()}")
    return out


def identify_payload(bag: Path, out: Path) -> bool:
    """``pneumatic-cascade identify --only mass`` on a run of the payload; False if it
    failed."""
    argv = [sys.executable, "-m", "pneumatic_cascade.cli", "identify", str(bag), "--out", str(out)]
    argv += ["--only", "mass"]
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        print(f"identify {bag}: exit {r.returncode}: {r.stderr.strip()[-300:]}", flush=True)
    return r.returncode == 0


def parse_variant(text: str):
    label, _, rest = text.partition("=")
    files, _, sets = rest.partition(";")
    return (
        label,
        [f for f in files.split(",") if f],
        [s for s in sets.split(";") if s],
    )


def ros_run(files, sets, mass, duration, bag, domain, keep=None):
    argv = [sys.executable, "-m", "pneumatic_cascade.cli", "up", "--no-composed", "--quiet"]
    argv += ["--mass", str(mass), "--duration", str(duration), "--bag", str(bag), "--overwrite"]
    argv += ["--domain-id", str(domain)]
    for f in [str(p) for p in ros_default_paths()] + files:
        argv += ["--config", f]
    for s in sets:
        argv += ["--set", s]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    rc = subprocess.run(argv, env=env, cwd=ROOT, capture_output=True, text=True).returncode
    m = compute_metrics(load_run(bag))
    if keep is not None:
        keep(bag)
    tr, va = m["tracking"], m["valve"]
    return {
        "rc": rc,
        "peak_mm": tr["peak_error_m"] * 1e3,
        "rms_mm": tr["rms_error_m"] * 1e3,
        "sat_pct": va["saturated_fraction"] * 100,
        "flip_pct": va["sign_flip_fraction"] * 100,
    }


def offline_run(files, sets, mass):
    cfg = load_config([*ros_default_paths(), *files], [*sets, f"plant.mass_kg={mass}"])
    m = simulate(cfg).metrics()
    return {
        "peak_mm": m["peak_error_m"] * 1e3,
        "rms_mm": m["rms_error_m"] * 1e3,
        "sat_pct": m["valve_saturated_fraction"] * 100,
        "flip_pct": m["voltage_sign_flip_fraction"] * 100,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--masses", default="0.3,1,3,10,30")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--variant", action="append", default=[])
    ap.add_argument(
        "--identified",
        help="the identified axis (identify --out); default: run the experiments and identify",
    )
    ap.add_argument("--true-model", action="store_true")
    ap.add_argument(
        "--identify-payload",
        action="store_true",
        help="per mass: identify the payload from the first variant's run (identify BAG) and "
        "load that file after --identified in the compensated variants",
    )
    ap.add_argument(
        "--extra",
        action="store_true",
        help="also: the compensated model with the kinematic prediction and on-receive "
        "actuation, and with the tuned gains",
    )
    ap.add_argument("--domain-id", type=int, default=40 + os.getpid() % 50)
    ap.add_argument("--json")
    args = ap.parse_args()
    variants = [parse_variant(v) for v in args.variant]
    if not variants:
        variants = [
            ("robust", [], []),
            ("paper", [str(ROOT / "config/controller_paper.yaml")], []),
            ("compensated", [], []),
        ]
    masses = [float(m) for m in args.masses.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.identified is None:
            args.identified = str(identify_axis(Path(tmp), args.domain_id))
        for mass in masses:
            todo = list(variants)
            payload = Path(tmp) / f"payload_{mass:g}.yaml"
            comp_files = [args.identified] + ([str(payload)] if args.identify_payload else [])
            if args.extra:
                todo.append(
                    (
                        "comp_kinematic",
                        comp_files,
                        [
                            "simulator.actuation=on_receive",
                            "controller.delay_compensation_mode=kinematic",
                        ],
                    )
                )
                todo.append(
                    (
                        "comp_tuned",
                        comp_files,
                        [
                            "controller.kd_n_s_per_m=1500",
                            "controller.lambda_per_s=60",
                            "controller.boundary_layer_pa=5000",
                        ],
                    )
                )
            if args.true_model:
                cfg = load_config(ros_default_paths(), [f"plant.mass_kg={mass}"])
                todo.append(("true_model", [], true_model(cfg)))
            for j, (label, files, sets) in enumerate(todo):
                if label == "compensated":
                    files = comp_files
                if label.startswith("comp") and args.identify_payload and not payload.exists():
                    print(f"{label:12s} {mass:5g} kg  skipped: no payload identification")
                    continue
                off = offline_run(files, sets, mass)

                def keep(bag, first=(j == 0)):
                    if first and args.identify_payload:
                        identify_payload(bag, payload)

                ros = [
                    ros_run(
                        files,
                        sets,
                        mass,
                        args.duration,
                        Path(tmp) / f"b{i}",
                        args.domain_id,
                        keep if i == 0 else None,
                    )
                    for i in range(args.repeats)
                ]
                med = {k: statistics.median(r[k] for r in ros) for k in ros[0]}
                rows.append({"variant": label, "mass_kg": mass, "offline": off, "ros": ros})
                print(
                    f"{label:12s} {mass:5g} kg  ROS peak {med['peak_mm']:6.3f} mm "
                    f"RMS {med['rms_mm']:6.3f}  sat {med['sat_pct']:5.2f} %  "
                    f"flips {med['flip_pct']:5.2f} %  | offline peak {off['peak_mm']:6.3f} mm "
                    f"RMS {off['rms_mm']:6.3f} sat {off['sat_pct']:5.2f} % "
                    f"flips {off['flip_pct']:5.2f} %"
                    + ("" if all(r["rc"] == 0 for r in ros) else "  (up exit code != 0)"),
                    flush=True,
                )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
