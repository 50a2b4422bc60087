"""``pneumatic-cascade calibrate``: the calibration procedure of
:mod:`pneumatic_cascade.hardware.calibration` on the I/O device (pressure transducers' zero,
valve null and polarity, position sensor's ends), written as a params file to load after the
map (``pneumatic-cascade up --config ... --config FILE``, the valve driver's
``--params-file``)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from .emulate import add_map_args, map_files
from .errors import UserError
from .sim import _positive_float

_PROMPTS = {
    "pressure-zero": "turn the supply OFF and exhaust both chambers",
    "supply-on": "turn the supply ON",
}


def _print_step(res) -> None:
    print(f"{res.name} ({res.duration_s:.1f} s)")
    w = max((len(k) for k, _ in res.rows), default=0)
    for k, v in res.rows:
        print(f"  {k:<{w}}  {v}")
    sys.stdout.flush()


def cmd_calibrate(args) -> int:
    from ..core.config import load_config
    from ..hardware.calibration import (
        SUPPLY_ON_STEPS,
        CalibrationRefused,
        CalibrationSettings,
        calibrate,
        parse_steps,
        write_params,
    )
    from ..hardware.interface import HardwareError, make_backend
    from .sim import _config_from_args

    files = map_files(args, "calibrate")
    map_path = files[-1]
    if args.host is not None or args.port is not None:
        args.set = [*args.set, "driver.backend=modbus_tcp"]
        if args.host is not None:
            args.set.append(f"driver.host={args.host}")
        if args.port is not None:
            if not 1 <= args.port <= 65535:
                raise UserError(f"calibrate: --port {args.port}: must lie in [1, 65535]")
            args.set.append(f"driver.port={args.port}")
    cfg = _config_from_args(args)
    if cfg.driver.backend == "sim" and not any(
        str(x).replace(" ", "").startswith("driver.backend=") for x in args.set or ()
    ):
        raise UserError(
            "calibrate: driver.backend = 'sim' (the simulated axis): name the device "
            "(--host/--port, or driver.* in a --config file), or --set driver.backend=sim "
            "to calibrate the simulation"
        )
    steps = parse_steps(args.steps)
    kw = {}
    if args.cycle_rate:
        kw["rate_hz"] = args.cycle_rate
    if args.force_limit:
        kw["force_limit_n"] = args.force_limit
    settings = CalibrationSettings(**kw)
    out = Path(args.out)
    try:
        hw = make_backend(cfg, time.monotonic_ns)
        hw.open()
    except HardwareError as exc:
        raise UserError(f"calibrate: cannot open the I/O device: {exc}") from None
    print(f"calibrate: {hw.description}, map {map_path}, steps {', '.join(steps)}", flush=True)
    prompt = sys.stdin.isatty() and not args.no_prompt
    state = {"step": steps[0], "supply_off": False}

    def before(name: str) -> None:
        state["step"] = name
        if not prompt:
            return
        what = None
        if name == "pressure-zero":
            what, state["supply_off"] = _PROMPTS["pressure-zero"], True
        elif name in SUPPLY_ON_STEPS and state["supply_off"]:
            what, state["supply_off"] = _PROMPTS["supply-on"], False
        if what:
            input(f"calibrate: {name}: {what}, then press Enter ")

    try:
        res = calibrate(hw, cfg, steps, settings, before_step=before, on_step=_print_step)
    except CalibrationRefused as exc:
        raise UserError(f"calibrate: {exc}") from None
    except HardwareError as exc:
        raise UserError(f"calibrate: {state['step']}: I/O failed: {exc}") from None
    finally:
        hw.close()
    write_params(res, out)
    load_config([*files, out])  # the file must load where it is meant to
    keys = ", ".join(sorted(res.keys)) or "none"
    print(f"calibrate: wrote {out} ({keys})")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibrate the axis on its I/O device: pressure zero, valve null/polarity, ends",
        description="Run the calibration steps on the I/O device (safe-state always first) and "
        "write the corrected keys (io_position, io_pressure1/2, valve.null_voltage_v, "
        "valve.polarity) as a params file to load after the map. pressure-zero needs the supply "
        "off and the chambers vented, null-polarity and ends the supply on; on a terminal the "
        "command asks before each switch.",
    )
    add_map_args(p, "driver.backend=modbus_rtu")
    p.add_argument(
        "--steps",
        default="safe-state,pressure-zero,null-polarity,ends",
        help="comma-separated steps, run in this order whatever the order given: safe-state "
        "(always, first), pressure-zero, null-polarity, ends (default: all four)",
    )
    p.add_argument("--out", metavar="FILE", required=True, help="params file to write")
    p.add_argument(
        "--host",
        default=None,
        help="Modbus TCP host (default: driver.host); with --host or --port the backend is "
        "modbus_tcp",
    )
    p.add_argument("--port", type=int, default=None, help="Modbus TCP port (default: driver.port)")
    p.add_argument(
        "--rate",
        dest="cycle_rate",
        type=_positive_float,
        metavar="HZ",
        help="I/O cycle rate (default 250 Hz)",
    )
    p.add_argument(
        "--force-limit",
        type=_positive_float,
        metavar="N",
        help="largest cylinder force A·|p1 - p2| while moving to the ends (default 80 N)",
    )
    p.add_argument(
        "--no-prompt", action="store_true", help="never ask to switch the supply (scripts)"
    )
    p.set_defaults(func=cmd_calibrate)
