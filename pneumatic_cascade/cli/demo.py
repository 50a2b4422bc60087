"""``pneumatic-cascade demo``: what ``make demo`` runs.

The offline payload-mass sweep (paper Fig. 4/5), then the paper scenario on the four ROS 2 nodes for
about 10 s (``pneumatic-cascade up``) with the tracking error and loop timing computed from the
bag, then the analysis report of that bag (``pneumatic-cascade analyze --report``).
"""

from __future__ import annotations

import argparse
import importlib.util


def cmd_demo(args) -> int:
    from . import main as cli_main

    print("== offline: paper scenario over payload masses (pneumatic-cascade sweep) ==", flush=True)
    rc = cli_main(
        ["sweep", "--masses", "0.3,1,3,10,30", "--out", "out/demo", "--json", "out/demo/sweep.json"]
    )
    if rc:
        return rc
    if importlib.util.find_spec("pneumatic_cascade.cli.up") is None:
        print("(the ROS 2 run is not available in this build)")
        return 0
    print("\n== ROS 2: the four nodes, 10 s (pneumatic-cascade up) ==", flush=True)
    rc = cli_main(
        [
            "up",
            "--duration",
            str(args.duration),
            "--bag",
            args.bag,
            "--summary",
            "--overwrite",
            "--quiet",
        ]
    )
    if rc:
        return rc
    print("\n== analysis of the recorded bag (pneumatic-cascade analyze) ==", flush=True)
    return cli_main(
        [
            "analyze",
            args.bag,
            "--out",
            "out/demo/analysis",
            "--report",
            "out/demo/report.html",
            "--json",
            "out/demo/analysis.json",
        ]
    )


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="what `make demo` runs: offline sweep, then the ROS 2 run",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--duration", type=float, default=10.0, help="ROS run length [s]")
    p.add_argument("--bag", default="runs/demo", help="bag directory of the ROS run")
    p.set_defaults(func=cmd_demo)
