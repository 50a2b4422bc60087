"""``pneumatic-cascade experiment``: run an identification experiment
(:mod:`pneumatic_cascade.ident.experiments`) and record its bag for ``pneumatic-cascade identify``.

``experiment --list`` prints each experiment with its duration and needs. ``experiment NAME``
runs it on the ROS system through ``pneumatic-cascade up`` (its exit codes: 3 when the axis ended
tripped); ``--offline`` runs the offline closed loop instead and writes the bag as ``simulate
--bag`` does.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List

from ..core.config import ROS_FILES
from .errors import UserError


def _format_list(files, overrides) -> str:
    from ..ident.experiments import EXPERIMENTS, duration_s, experiment_config

    lines = []
    for exp in EXPERIMENTS.values():
        lo, hi = exp.mass_range_kg
        lines.append(f"{exp.name:<11} {exp.purpose}")
        try:
            cfg, _ = experiment_config(exp.name, files, overrides)
            t_off = duration_s(cfg, start_m=cfg.plant.initial_position_m)
            t_ros = duration_s(cfg)
            lines.append(
                f"{'':<11} duration {t_off:.0f} s offline, up to {t_ros:.0f} s on the ROS "
                "system (positioning from an unknown start)"
            )
        except ValueError as exc:
            lines.append(f"{'':<11} cannot run on this configuration: {exc}")
        lines.append(
            f"{'':<11} needs: {exp.needs}; cylinder.stroke_m >= {exp.min_stroke_m:g} m; "
            f"supply >= {exp.min_supply_pa / 1e5:g} bar abs; moving mass (plant.mass_kg) "
            f"{lo:g}-{hi:g} kg"
        )
    return "\n".join(lines)


def _up_options(args) -> List[str]:
    """The ``up`` options the user gave, in ``up``'s spelling."""
    out: List[str] = []
    if args.hardware:
        out += ["--hardware", args.hardware]
    if args.map:
        out += ["--map", args.map]
    if args.domain_id is not None:
        out += ["--domain-id", str(args.domain_id)]
    for flag in ("emulate", "composed", "realtime"):
        value = getattr(args, flag)
        if value is not None:
            out.append(f"--{flag}" if value else f"--no-{flag}")
    for flag in ("overwrite", "quiet", "summary"):
        if getattr(args, flag):
            out.append(f"--{flag}")
    return out


def cmd_experiment(args) -> int:
    from ..ident.experiments import get_experiment, ros_up_argv, run_offline
    from . import up

    files = [Path(f) for f in args.config or ()]
    for f in files:
        if not f.is_file():
            raise UserError(f"config file '{f}' not found")
    overrides = list(args.set or ())
    if args.mass is not None:
        overrides.append(f"plant.mass_kg={args.mass!r}")
    if args.list:
        print(_format_list(files, overrides))
        return 0
    if not args.name:
        raise UserError("name an experiment (or --list them)")
    exp = get_experiment(args.name)
    bag = (
        Path(args.bag) if args.bag else up.default_bag_path(Path("runs") / "experiments" / exp.name)
    )
    if not args.offline:
        argv = ["up", *ros_up_argv(exp.name, files, overrides, ["--bag", str(bag)])]
        argv += _up_options(args)
        parser = argparse.ArgumentParser(prog="pneumatic-cascade experiment")
        up.register(parser.add_subparsers())
        print(f"experiment {exp.name}: pneumatic-cascade {' '.join(argv)}", file=sys.stderr)
        return up.cmd_up(parser.parse_args(argv))
    up.refuse_existing_bag(bag, args.overwrite)
    res = run_offline(exp.name, bag, files, overrides)
    y, e = res.array("y_m"), res.array("y_err_m")
    print(
        f"experiment {exp.name} (offline): {res.ticks} ticks, "
        f"{res.ticks / res.cfg.controller.control_rate_hz:.1f} s, "
        f"y in [{y.min():.4f}, {y.max():.4f}] m, max |y - y_d| = {abs(e).max() * 1e3:.2f} mm, "
        f"{res.wall_time_s:.1f} s wall time"
    )
    print(f"bag: {bag}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "experiment",
        help="run an identification experiment (stribeck, presliding, valve) and record its bag",
        description="Run an identification experiment on the ROS system (through "
        "`pneumatic-cascade up`; --offline: the offline closed loop) and record an MCAP bag for "
        "`pneumatic-cascade identify`. The configuration is the ROS system's (config/axis.yaml, "
        "controller.yaml, controller_robust.yaml, trajectory.yaml), then --config files, the "
        "experiment's keys, --set.",
    )
    p.add_argument("name", nargs="?", metavar="NAME", help="the experiment (see --list)")
    p.add_argument("--list", action="store_true", help="list the experiments: duration, needs")
    p.add_argument(
        "--bag", metavar="PATH", help="bag to write (default runs/experiments/NAME/<timestamp>)"
    )
    p.add_argument("--offline", action="store_true", help="the offline closed loop, not ROS")
    p.add_argument(
        "--config",
        "-c",
        action="append",
        metavar="FILE",
        help="ROS params file (repeatable, in order; e.g. your axis, "
        "config/sensors_realistic.yaml). Unlike up's and simulate's --config, which replace "
        "the default files, these are appended: loaded after the ROS system's files (config/"
        + ", ".join(ROS_FILES)
        + "), before the experiment's keys",
    )
    p.add_argument(
        "--set",
        "-s",
        action="append",
        metavar="KEY=VALUE",
        help="override one parameter, also one the experiment sets (repeatable)",
    )
    p.add_argument("--mass", type=float, metavar="KG", help="moving mass (plant.mass_kg)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag")
    g = p.add_argument_group("ROS system (passed to `pneumatic-cascade up`)")
    g.add_argument("--hardware", choices=("sim", "modbus"), help="valve side (default sim)")
    g.add_argument("--map", metavar="FILE", help="register map (--hardware modbus)")
    g.add_argument(
        "--emulate",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="--hardware modbus: start the emulated I/O module (default, as up); "
        "--no-emulate: the device of the config (driver.*)",
    )
    g.add_argument(
        "--composed",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the four nodes in one process (default, as up); --no-composed: one process per node",
    )
    g.add_argument(
        "--realtime",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="SCHED_FIFO where permitted (default, as up; see up --help); --no-realtime: "
        "normal scheduling",
    )
    g.add_argument("--domain-id", type=int, metavar="N", help="ROS_DOMAIN_ID")
    g.add_argument("--quiet", action="store_true", help="do not forward the nodes' output")
    g.add_argument("--summary", action="store_true", help="print the bag summary at the end")
    p.set_defaults(func=cmd_experiment)
