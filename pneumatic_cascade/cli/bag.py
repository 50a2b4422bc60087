"""``pneumatic-cascade analyze``, ``play`` and ``replay``: work with recorded bags.

* ``analyze BAG [BAG ...]``: figures of each run (table, ``--json``), PNG figures with the runs
  overlaid (``--out``), optional single-file report (``--report x.html`` or ``x.md``); see
  :mod:`pneumatic_cascade.analysis`. ROS-free.
* ``replay BAG``: re-run the controller offline on the recorded samples and compare its commands
  with the recorded ones (``--check`` for a regression check, ``--set``/``--params-file`` for
  other gains); see :mod:`pneumatic_cascade.analysis.replay`. ROS-free.
* ``bag repair BAG`` (alias ``bag reindex``): rewrite a bag cut by a killed recorder as a complete
  MCAP with metadata.yaml; see :mod:`pneumatic_cascade.bag.repair`. ROS-free.
* ``play BAG``: republish the bag's messages (raw CDR) on their topics with the recorded timing,
  since ``ros2 bag play`` is not available everywhere. Needs rclpy.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

# Option mistakes raise AnalysisError (a BagError, which cli.main prints as one line, exit 2): a
# cli.UserError raised here would not be caught under ``python -m pneumatic_cascade.cli``, where the
# cli module exists twice (as __main__ and as pneumatic_cascade.cli).
from ..analysis.reading import AnalysisError as UserError


def _float(text: str, what: str = "value", positive: bool = False, nonneg: bool = False) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(x) or (positive and x <= 0) or (nonneg and x < 0):
        raise argparse.ArgumentTypeError(
            f"{text!r}: must be a {'positive' if positive else 'non-negative'} number"
        )
    return x


def _pos(text):
    return _float(text, positive=True)


def _nonneg(text):
    return _float(text, nonneg=True)


def _window(text: str):
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected T0:T1 in seconds, e.g. 2:8.28"
        ) from None
    if not (math.isfinite(a) and math.isfinite(b) and b > a):
        raise argparse.ArgumentTypeError(f"{text!r}: expected T0:T1 with T1 > T0")
    return a, b


def _add_topic_args(p) -> None:
    p.add_argument(
        "--namespace",
        metavar="NS",
        help="namespace of the axis in the bag, e.g. /axis2 (default: root, or the only "
        "namespace the bag has)",
    )
    p.add_argument(
        "--remap",
        action="append",
        default=[],
        metavar="CONTRACT=BAG_TOPIC",
        help="read contract topic CONTRACT from BAG_TOPIC, e.g. joint_states=/axis/js (repeatable)",
    )


def _progress(args) -> Optional[bool]:
    return False if args.quiet else None


# ----------------------------------------------------------------------------- analyze
def cmd_analyze(args) -> int:
    from ..analysis import compute_metrics, load_run, parse_remaps
    from ..analysis.report import format_table, read_status, write_json, write_report

    remaps = parse_remaps(args.remap)
    if args.label and len(args.label) != len(args.bags):
        raise UserError(
            f"--label given {len(args.label)} time(s) for {len(args.bags)} bag(s): give one per bag"
        )
    runs = []
    for i, path in enumerate(args.bags):
        run = load_run(
            path,
            namespace=args.namespace,
            remaps=remaps,
            label=args.label[i] if args.label else None,
            progress=_progress(args),
        )
        m = compute_metrics(
            run,
            window=args.window,
            window_start_s=args.window_start,
            window_length_s=args.window_length,
            window_periods=args.window_periods,
            cutoff_hz=args.cutoff,
        )
        runs.append((run, m))
        rate = run.messages_read / run.read_seconds if run.read_seconds > 0 else float("nan")
        src = run.recording.get("source") or run.library or "unknown writer"
        print(
            f"{path}: {run.label} | {src} | {run.messages_read} messages read in "
            f"{run.read_seconds:.2f} s ({rate:,.0f} msgs/s) | {read_status(m)}"
        )
    records = [m for _, m in runs]
    print()
    print(format_table(records))
    print()
    for run, m in runs:
        print(f"[{run.label}] window: {m.get('window_source')}")
        print(f"[{run.label}] position error: {m.get('tracking', {}).get('error_source', '-')}")
        print(f"[{run.label}] p~delta: {m.get('pressure', {}).get('source', '-')}")
        for note in m.get("notes", []):
            print(f"[{run.label}] note: {note}")
    figures: List[Path] = []
    if not args.no_plots:
        from ..analysis.plots import plot_runs

        figures = plot_runs(runs, args.out)
        for f in figures:
            print(f"figure:  {f}")
    if args.json:
        print(f"json:    {write_json(args.json, records)}")
    if args.report:
        if not figures:
            from ..analysis.plots import plot_runs

            figures = plot_runs(runs, Path(args.report).with_suffix("").as_posix() + "_figures")
        print(f"report:  {write_report(args.report, records, figures)}")
    return 0


# ----------------------------------------------------------------------------- replay
def cmd_replay(args) -> int:
    import json

    from ..analysis import load_run, parse_remaps
    from ..analysis.replay import format_stats, plot_replay, replay, replay_config
    from ..analysis.report import _jsonable, read_status

    run = load_run(
        args.bag,
        namespace=args.namespace,
        remaps=parse_remaps(args.remap),
        progress=_progress(args),
        streams=(
            "joint_states",
            "chamber1/pressure",
            "chamber2/pressure",
            "reference",
            "valve_command",
            "controller/state",
        ),
    )
    cfg, changes, notes = replay_config(run, args.params_file, args.set)
    res = replay(
        run, cfg, reference=args.reference, tolerance_v=args.tolerance, config_changes=changes
    )
    s = res.stats()
    src = run.recording.get("source") or run.library or "unknown writer"
    print(
        f"replay of {args.bag} ({run.label} | {src} | {read_status({'run': {'read': _read(run)}})})"
    )
    print(format_stats(s))
    for n in notes + res.notes + [n for n in run.notes if "config" in n]:
        print(f"note: {n}")
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_replay(res, args.plot, run.label)
        print(f"plot:    {args.plot}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(
            json.dumps(_jsonable({"bag": args.bag, **s, "notes": notes + res.notes}), indent=2)
        )
        print(f"json:    {args.json}")
    if args.check:
        ok = s["ticks_checkable"] > 0 and s["ticks_differing_checkable"] == 0
        if ok:
            msg = "PASS: the replayed controller reproduces every checkable recorded command"
            if s["ticks_after_a_gap"]:
                msg += (
                    " (%d ticks after a missing sensor sample not checked)" % s["ticks_after_a_gap"]
                )
        elif s["ticks_checkable"] == 0:
            msg = "FAIL: no command could be checked"
        else:
            msg = "FAIL: %d of %d checkable commands differ by more than %g V" % (
                s["ticks_differing_checkable"],
                s["ticks_checkable"],
                s["tolerance_v"],
            )
        print("check: " + msg)
        return 0 if ok else 1
    return 0


def _read(run) -> Dict:
    from ..analysis.figures import _lost

    return _lost(run)


# ----------------------------------------------------------------------------- play
def _qos_from_recorded(info, fallback_topic):
    """rclpy QoSProfile from the recorded offered_qos_profiles (names or ints), else the
    contract's."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    try:
        profiles = info.qos_profiles
    except Exception:  # noqa: BLE001 - unparsable YAML: use the fallback
        profiles = []
    if profiles:
        p = profiles[0]

        def pick(value, enum, names, default):
            if isinstance(value, int) and not isinstance(value, bool):
                try:
                    return enum(value)
                except ValueError:
                    return default
            return names.get(str(value).lower(), default)

        rel = pick(
            p.get("reliability"),
            ReliabilityPolicy,
            {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT},
            ReliabilityPolicy.RELIABLE,
        )
        dur = pick(
            p.get("durability"),
            DurabilityPolicy,
            {
                "volatile": DurabilityPolicy.VOLATILE,
                "transient_local": DurabilityPolicy.TRANSIENT_LOCAL,
            },
            DurabilityPolicy.VOLATILE,
        )
        hist = pick(
            p.get("history"),
            HistoryPolicy,
            {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL},
            HistoryPolicy.KEEP_LAST,
        )
        if rel not in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
            rel = ReliabilityPolicy.RELIABLE
        if dur not in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
            dur = DurabilityPolicy.VOLATILE
        if hist not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL):
            hist = HistoryPolicy.KEEP_LAST
        depth = int(p.get("depth") or 10)
        return QoSProfile(
            history=hist, depth=max(depth, 1), reliability=rel, durability=dur
        ), "recorded"
    if fallback_topic is not None:
        from ..core.topics import qos_profile

        return qos_profile(fallback_topic), "contract"
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    ), "default"


def _select_play_topics(infos, wanted: List[str]) -> List[str]:
    if not wanted:
        return list(infos)
    out = []
    for w in wanted:
        cands = [w, "/" + w.lstrip("/"), w.lstrip("/")]
        hit = next((c for c in cands if c in infos), None)
        if hit is None:
            hit = next((n for n in infos if n.endswith("/" + w.strip("/"))), None)
        if hit is None:
            raise UserError(
                f"--topics {w}: the bag has no such topic (it has: {', '.join(sorted(infos))})"
            )
        if hit not in out:
            out.append(hit)
    return out


def _sleep_until(target: float) -> None:
    while True:
        d = target - time.perf_counter()
        if d <= 0:
            return
        time.sleep(d if d < 0.05 else 0.05)


def cmd_play(args) -> int:
    from ..analysis.reading import opened_bag

    with opened_bag(args.bag) as (bag, _info, decomp, notes):
        for n in notes:
            if not args.quiet:
                print(f"note: {n}", file=sys.stderr)
        return _play(args, bag, decomp)


def _play(args, bag, decomp) -> int:
    import importlib
    import os
    import signal

    from ..bag.qos import find_contract_topic

    infos = bag.topics
    names = _select_play_topics(infos, args.topics or [])
    remap = {}
    for text in args.remap:
        sep = ":=" if ":=" in text else "="
        if sep not in text:
            raise UserError(f"--remap {text!r} must look like bag_topic=output_topic")
        a, b = (s.strip() for s in text.split(sep, 1))
        src = next((c for c in (a, "/" + a.lstrip("/"), a.lstrip("/")) if c in infos), None)
        if src is None:
            raise UserError(f"--remap {text}: the bag has no topic {a}")
        remap[src] = b
    classes = {}
    for n in names:
        t = infos[n].msg_type
        try:
            pkg, _, typ = t.split("/")
            classes[n] = getattr(importlib.import_module(f"{pkg}.msg"), typ)
        except (ValueError, ImportError, AttributeError):
            print(f"warning: {n}: message type {t} is not installed, not played", file=sys.stderr)
    if not classes:
        raise UserError("no topic of the bag can be played (message types not installed)")
    if "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ:
        print(
            "note: ROS_AUTOMATIC_DISCOVERY_RANGE is not set (DDS discovery may leave this host)",
            file=sys.stderr,
        )

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    def _term(*_a):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = None
    published: Dict[str, int] = {n: 0 for n in classes}
    late: List[float] = []
    t_wall0 = time.perf_counter()
    try:
        node = rclpy.create_node("bag_player")
        pubs = {}
        for n, cls in classes.items():
            qos, how = _qos_from_recorded(infos[n], find_contract_topic(n))
            out = remap.get(n, n)
            pubs[n] = node.create_publisher(cls, out, qos)
            if not args.quiet:
                print(
                    f"  {n} -> {pubs[n].topic_name} ({infos[n].msg_type}, QoS {how}: "
                    f"{qos.reliability.name.lower()}, depth {qos.depth}, "
                    f"{infos[n].message_count} msgs)",
                    file=sys.stderr,
                )
        if args.wait_for_subscribers > 0:
            deadline = time.perf_counter() + args.wait_for_subscribers
            while time.perf_counter() < deadline and any(
                p.get_subscription_count() == 0 for p in pubs.values()
            ):
                time.sleep(0.02)
            missing = [n for n, p in pubs.items() if p.get_subscription_count() == 0]
            if missing and not args.quiet:
                print(
                    f"  no subscriber after {args.wait_for_subscribers:g} s on: "
                    f"{', '.join(missing)}",
                    file=sys.stderr,
                )
        if args.delay > 0:
            time.sleep(args.delay)
        start = bag.start_time
        if start is None:
            raise UserError(f"{args.bag}: the bag holds no message")
        first = start + int(round(args.start_offset * 1e9))
        last = None if args.duration is None else first + int(round(args.duration * 1e9))
        rate = args.rate
        loops = 0
        sel = list(classes)
        while True:
            t_wall0 = time.perf_counter()
            for topic, lt, _pt, data in bag.iter_messages(topics=sel, order="log_time"):
                if lt < first:
                    continue
                if last is not None and lt > last:
                    break
                target = t_wall0 + (lt - first) * 1e-9 / rate
                now = time.perf_counter()
                if target > now:
                    _sleep_until(target)
                else:
                    late.append(now - target)
                pubs[topic].publish(data if decomp is None else decomp(data))
                published[topic] += 1
            loops += 1
            if not args.loop:
                break
        # let reliable writers hand over the last samples before the node goes away
        time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    wall = time.perf_counter() - t_wall0
    total = sum(published.values())
    if not args.quiet:
        from ..analysis.figures import percentiles

        lag = percentiles(late if late else [0.0], 1e3)
        print(
            f"played {total} messages on {len(published)} topics in {wall:.2f} s "
            f"(rate x{args.rate:g}); "
            f"{len(late)} published behind schedule, lag p99 {lag['p99']:.2f} ms, "
            f"max {lag['max']:.2f} ms",
            file=sys.stderr,
        )
        rep = bag.report
        if not rep.ok:
            print(f"note: bag damaged or cut: {rep}", file=sys.stderr)
    for n, c in published.items():
        print(f"{n}: {c}")
    return 0


# ----------------------------------------------------------------------------- bag repair
def cmd_bag_repair(args) -> int:
    from ..bag.repair import repair_bag

    for line in repair_bag(args.bag, out=args.out).lines():
        print(line)
    return 0


def _register_bag(sub) -> None:
    p = sub.add_parser(
        "bag",
        help="bag maintenance: repair (reindex) a bag cut by a killed recorder",
        description="Bag maintenance commands.",
    )
    bsub = p.add_subparsers(dest="bag_command", metavar="SUBCOMMAND")
    bsub.required = True
    r = bsub.add_parser(
        "repair",
        aliases=["reindex"],
        help="rewrite a cut bag as a complete MCAP (summary, footer, metadata.yaml)",
        description="Rewrite a bag whose recorder was killed (no summary/footer, no "
        "metadata.yaml) as a complete MCAP with every recoverable message, "
        "readable by rosbags and ros2 bag. In place by default: the "
        "original is kept as <file>.orig. A complete bag is left untouched.",
    )
    r.add_argument("bag", metavar="BAG", help="bag directory (one .mcap file) or .mcap file")
    r.add_argument(
        "--out",
        metavar="OUT",
        help="write the repaired bag to OUT instead (OUT.mcap: a bare file, else a bag "
        "directory with metadata.yaml); the input is left alone",
    )
    r.set_defaults(func=cmd_bag_repair)


# ----------------------------------------------------------------------------- register
def register(sub) -> None:
    p = sub.add_parser(
        "analyze",
        help="figures, plots and a report of recorded runs (MCAP bags)",
        description="Analyse one or more bags (ours, simulate --bag, ros2 bag record -s mcap, "
        "rosbags): tracking, pressure, valve chattering, control timing, run "
        "metadata; several bags are overlaid in the figures.",
    )
    p.add_argument(
        "bags", nargs="+", metavar="BAG", help="bag directory (metadata.yaml + .mcap) or .mcap file"
    )
    _add_topic_args(p)
    p.add_argument(
        "--label",
        action="append",
        metavar="TEXT",
        help="legend label, one per bag in order (default: mass / file name)",
    )
    p.add_argument(
        "--window",
        type=_window,
        metavar="T0:T1",
        help="steady-state window [s] after the trajectory start (default: 2 s + 2 periods "
        "of the sinusoid, else 2 s to the end)",
    )
    p.add_argument("--window-start", type=_nonneg, metavar="S", help="window start [s] (default 2)")
    p.add_argument("--window-length", type=_pos, metavar="S", help="window length [s]")
    p.add_argument(
        "--window-periods",
        type=_pos,
        metavar="N",
        help="window length in sinusoid periods (default 2)",
    )
    p.add_argument(
        "--cutoff",
        type=_pos,
        default=50.0,
        metavar="HZ",
        help="chattering: power of U above this frequency (default 50 Hz)",
    )
    p.add_argument(
        "--out",
        default="out/analyze",
        metavar="DIR",
        help="folder for the PNG figures (default out/analyze)",
    )
    p.add_argument("--no-plots", action="store_true", help="no PNG figures")
    p.add_argument("--json", metavar="PATH", help="write all figures, one record per bag")
    p.add_argument(
        "--report", metavar="PATH", help="single-file report: .html (self-contained) or .md"
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser(
        "replay",
        help="re-run the controller on a bag's samples, compare the commands",
        description="Recompute every recorded valve command from the recorded sensor sample "
        "and reference; with the recorded gains the difference must be zero "
        "(--check), with other gains it shows what they would have commanded.",
    )
    p.add_argument("bag", metavar="BAG")
    _add_topic_args(p)
    p.add_argument(
        "--params-file",
        action="append",
        default=[],
        metavar="FILE",
        help="ROS params YAML applied over the recorded config (repeatable)",
    )
    p.add_argument(
        "--set",
        "-s",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one parameter, e.g. --set controller.kd_n_s_per_m=800",
    )
    p.add_argument(
        "--reference",
        choices=("auto", "stamp", "extrapolate"),
        default="auto",
        help="how the controller got its reference: same-stamp message (simulate --bag) or "
        "extrapolated to the sensor stamp (ROS run); default: from the bag's source",
    )
    p.add_argument(
        "--tolerance",
        type=_nonneg,
        default=1e-9,
        metavar="V",
        help="a tick differs if |dU| exceeds this (default 1e-9 V)",
    )
    p.add_argument(
        "--check", action="store_true", help="exit 1 unless every replayed command matches"
    )
    p.add_argument("--plot", metavar="PATH", help="write the comparison plot (PNG)")
    p.add_argument("--json", metavar="PATH", help="write the deviation figures")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser(
        "play",
        help="republish a bag's messages with the recorded timing (needs rclpy)",
        description="Publish a bag's messages (raw CDR) on their topics with the recorded "
        "timing, like ros2 bag play.",
    )
    p.add_argument("bag", metavar="BAG")
    p.add_argument(
        "--rate", type=_pos, default=1.0, metavar="FACTOR", help="playback speed factor (default 1)"
    )
    p.add_argument(
        "--start-offset", type=_nonneg, default=0.0, metavar="S", help="skip the first S seconds"
    )
    p.add_argument("--duration", type=_pos, metavar="S", help="play only S seconds of the bag")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="play only these topics")
    p.add_argument(
        "--remap",
        action="append",
        default=[],
        metavar="BAG_TOPIC=OUT",
        help="publish BAG_TOPIC as OUT (repeatable)",
    )
    p.add_argument("--loop", action="store_true", help="play again and again until interrupted")
    p.add_argument(
        "--wait-for-subscribers",
        type=_nonneg,
        default=0.0,
        metavar="S",
        help="wait up to S seconds until every topic has a subscriber",
    )
    p.add_argument(
        "--delay", type=_nonneg, default=0.0, metavar="S", help="sleep S seconds before playing"
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_play)

    _register_bag(sub)
