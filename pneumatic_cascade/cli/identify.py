"""``pneumatic-cascade identify BAG [BAG ...]``: identify the axis from recorded runs (ROS-free).

Reads the bags (:func:`pneumatic_cascade.ident.load_ident_data`), runs the valve, friction and
presliding fits (:func:`pneumatic_cascade.ident.identify`), prints a table (parameter, value,
unit, 95 % interval; residual and samples per fit; what could not be identified and why; the
per-edge conductance curve) and writes the identified ``model.*`` keys and
``estimator.mass_kg`` as a ROS 2 params file (``--out``), which :func:`load_config` validates.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
from pathlib import Path
from typing import Any, Dict, List

# Option mistakes raise AnalysisError (a BagError: one line, exit code 2, see cli/bag.py).
from ..analysis.reading import AnalysisError as UserError

DEFAULT_OUT = "config/identified.yaml"
#: ``--only`` groups: the keys each writes (of those identified)
ONLY = {
    "mass": ("model.mass_kg", "model.mass_feedforward", "estimator.mass_kg"),
    "friction": (
        "model.friction_compensation",
        "model.coulomb_n",
        "model.static_n",
        "model.stribeck_velocity_m_s",
        "model.viscous_n_s_per_m",
        "model.sigma0_n_per_m",
        "model.sigma1_n_s_per_m",
        "controller.kd_n_s_per_m",
    ),
    "valve": (
        "model.valve_map",
        "model.valve_sonic_conductance_m3_per_s_pa",
        "model.valve_critical_ratio",
        "model.valve_null_voltage_v",
        "model.valve_dead_zone_v",
    ),
}


def _nonneg_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 0")
    return n


def _fmt(x: float) -> str:
    return "%.5g" % x


def _residual(f) -> str:
    """ "<RMS> <unit> over <n> samples" of one fit ("" if it did not run)."""
    if f.samples and f.rms_residual == f.rms_residual:
        return "%s %s over %d samples" % (_fmt(f.rms_residual), f.residual_unit, f.samples)
    return ""


def format_table(ident) -> str:
    """Parameter, value, unit, 95 % interval and config key per fit, then the residuals."""
    rows = [("fit", "parameter", "value", "unit", "95 % CI", "written to")]
    for f in ident.fits:
        for e in f.estimates:
            ci = "±" + _fmt(e.ci95) if e.ci95 == e.ci95 else "-"
            if e.ci95_fit == e.ci95_fit:  # the fit's own part of the interval
                ci += " (fit ±%s)" % _fmt(e.ci95_fit)
            rows.append((f.fit, e.name, _fmt(e.value), e.unit, ci, e.key or "(not written)"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append("")
    lines.append(
        "95 % CI: the fit's own interval and the model-structure error in quadrature "
        "(docs/identification.md)"
    )
    for f in ident.fits:
        r = _residual(f)
        lines.append("%-10s residual RMS %s" % (f.fit, r) if r else "%-10s no fit" % f.fit)
    return "\n".join(lines)


def _when(start_ns: int) -> str:
    t = _dt.datetime.fromtimestamp(start_ns * 1e-9, tz=_dt.timezone.utc)
    return t.strftime("%Y-%m-%d %H:%M:%S UTC")


def params_file_text(ident, data, params: Dict[str, Any]) -> str:
    """The ROS 2 params file: a header (bags, their start times, residuals, what was not
    identified) and ``/**: ros__parameters:`` with the identified keys."""
    from ..core.config import params_yaml

    head: List[str] = ["Identified by pneumatic-cascade identify from:"]
    for src, t0, d in zip(data.sources, data.start_ns, data.delay_samples):
        head.append("  %s (recorded from %s, command delay %d sample(s))" % (src, _when(t0), d))
    if data.notes:
        head.append("Notes on the data:")
        head += ["  " + n for n in data.notes]
    head.append("Fit residuals (RMS):")
    for f in ident.fits:
        head.append("  %s: %s" % (f.fit, _residual(f) or "no fit"))
    if ident.not_identified:
        head.append("Not identified (the keys are not written):")
        head += ["  " + m for m in ident.not_identified]
    if ident.warnings:
        head.append("WARNING:")
        head += ["  " + w for w in ident.warnings]
    if "controller.kd_n_s_per_m" in params:
        head.append(
            "controller.kd_n_s_per_m is not identified: the damping gain of the loop with "
            "friction compensation (docs/decisions/compensated-gain.md)"
        )
    return "".join("# %s\n" % h for h in head) + params_yaml(params)


def cmd_identify(args) -> int:
    from ..analysis.reading import parse_remaps
    from ..core.config import ConfigError, coerce, load_config
    from ..ident import identify, load_ident_data, to_params

    data = load_ident_data(
        args.bags,
        delay_samples=args.delay_samples,
        namespace=args.namespace,
        remaps=parse_remaps(args.remap),
        allow_truncated=args.allow_truncated,
    )
    print(
        "%d bag(s), %d samples in %d segment(s), sample period %.4g ms"
        % (len(data.sources), len(data), len(data.segment_labels), data.sample_period_s * 1e3)
    )
    for n in data.notes:
        print("note: " + n)
    ident = identify(data)
    print()
    print(format_table(ident))
    for f in ident.fits:
        for n in f.notes:
            print("note (%s): %s" % (f.fit, n))
    for w in ident.warnings:
        print()
        print("WARNING: " + w)
    if ident.not_identified:
        print()
        print("not identified:")
        for m in ident.not_identified:
            print("  " + m)
    if ident.valve.curve is not None:
        print()
        print("valve: conductance per metering edge against the voltage [1e-8 m^3/(s Pa)]")
        print(ident.valve.curve.format())
    params = to_params(ident)
    if args.only:
        keep = {k for group in args.only for k in ONLY[group]}
        params = {k: v for k, v in params.items() if k in keep}
    for key in list(params):
        try:
            params[key] = coerce(key, params[key])
        except ConfigError as exc:
            print("note: not written: %s" % exc)
            del params[key]
    if not params:
        raise UserError(
            "nothing identified from %s: %s"
            % (", ".join(args.bags), "; ".join(ident.not_identified) or "no usable samples")
        )
    out = Path(args.out)
    tmp = out.with_name(out.name + ".tmp")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(params_file_text(ident, data, params))
        load_config([tmp])  # the file must load (validated) as written
        os.replace(tmp, out)
    except OSError as exc:
        raise UserError(f"--out {args.out}: cannot write the params file: {exc}") from None
    finally:
        tmp.unlink(missing_ok=True)
    print()
    print("params:  %s (%d keys)" % (out, len(params)))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "identify",
        help="identify the valve map, friction and mass from recorded runs (ROS-free)",
        description="Identify the valve map (C, b, U0, dead zone), the moving mass and the "
        "LuGre friction (Stribeck curve; sigma0 where the data allow) from one or more bags "
        "(offline or ROS runs); print the table and write the identified model.* keys and "
        "estimator.mass_kg as a ROS 2 params file.",
    )
    p.add_argument("bags", nargs="+", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument(
        "--out",
        "-o",
        default=DEFAULT_OUT,
        metavar="FILE",
        help=f"params file to write (default {DEFAULT_OUT})",
    )
    p.add_argument(
        "--only",
        action="append",
        choices=sorted(ONLY),
        help="write only this group's keys (repeatable), e.g. --only mass to re-identify a "
        "payload from an ordinary run without replacing the axis' valve and friction",
    )
    p.add_argument(
        "--delay-samples",
        type=_nonneg_int,
        default=None,
        metavar="N",
        help="samples between a valve command's sensor sample and the interval it is applied "
        "over (default: from the recorded config: simulator.actuation, "
        "simulation.command_delay_s)",
    )
    p.add_argument(
        "--namespace",
        metavar="NS",
        help="namespace of the axis in the bags, e.g. /axis2 (default: root, or the only one)",
    )
    p.add_argument(
        "--remap",
        action="append",
        default=[],
        metavar="CONTRACT=BAG_TOPIC",
        help="read contract topic CONTRACT from BAG_TOPIC (repeatable)",
    )
    p.add_argument(
        "--allow-truncated",
        action="store_true",
        help="identify from the readable part of a cut or damaged bag instead of refusing it",
    )
    p.set_defaults(func=cmd_identify)
