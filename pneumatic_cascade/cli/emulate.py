"""``pneumatic-cascade emulate``: the axis behind a register map as a Modbus device (TCP or RTU),
for the valve driver without hardware (:mod:`pneumatic_cascade.hardware.emulator`, whose doc lists
the fault-injection control registers)."""

from __future__ import annotations

import argparse
import gc
import math
import signal
import threading
from pathlib import Path

from .errors import UserError
from .sim import _positive_float, add_config_set_args


def add_map_args(p: argparse.ArgumentParser, set_example: str) -> None:
    """``--map``, ``--config``, ``--set`` of the commands that talk to an I/O device."""
    p.add_argument(
        "--map",
        metavar="FILE",
        default=None,
        help="register map (io_* sections); default: config/io_generic16.yaml",
    )
    add_config_set_args(p, "axis params file(s) before the map", set_example)


def map_files(args, command: str) -> list:
    """The params files of ``args``: ``--config`` (or the default axis files), then the map;
    ``args.config`` set to them (for :func:`~.sim._config_from_args`)."""
    from ..core.config import DEFAULT_MAP, config_dir, default_paths

    map_path = Path(args.map) if args.map else config_dir() / DEFAULT_MAP
    if not map_path.is_file():
        raise UserError(f"{command}: register map '{map_path}' does not exist")
    args.config = [*(args.config or default_paths()), map_path]
    return args.config


def cmd_emulate(args) -> int:
    from ..hardware.emulator import (
        CONTROL_ADDRESS,
        WATCHDOG_S,
        Emulator,
        EmulatorError,
        PtyLink,
    )
    from .sim import _config_from_args

    map_path = map_files(args, "emulate")[-1]
    cfg = _config_from_args(args)
    if not 1 <= args.port <= 65535 and not (args.port == 0 and not args.rtu):
        raise UserError(f"emulate: --port {args.port}: must lie in [1, 65535]")
    link = None
    serial_port = args.rtu
    if args.rtu == "pty":
        link = PtyLink()
        serial_port = link.device_a
    emu = Emulator(
        cfg,
        host=args.host,
        port=args.port,
        rate_hz=args.rate,
        serial_port=serial_port,
        control_address=CONTROL_ADDRESS if args.control_address is None else args.control_address,
        watchdog_s=WATCHDOG_S if args.watchdog is None else args.watchdog,
    )
    stop = threading.Event()

    def _stop(_sig, _frame):
        stop.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            emu.start()
        except EmulatorError as exc:
            raise UserError(str(exc)) from None
        # a device answers without pauses: the start-up objects are frozen, so a cyclic
        # collection traverses only what was allocated since (as the nodes do, run_nodes)
        gc.collect()
        gc.freeze()
        d = cfg.driver
        where = emu.address
        if serial_port:
            where += f" RTU {d.baud_rate} 8{d.parity}{d.stop_bits}"
            if link is not None:
                where += f" (driver side: driver.serial_port={link.device_b})"
        print(
            f"emulate: listening on {where} (map {map_path}, plant mass {cfg.plant.mass_kg:g} "
            f"kg, {emu.map.describe()}, control registers at {emu.control_address})",
            flush=True,
        )
        while not stop.wait(0.2):
            if emu.error is not None:
                raise UserError(f"emulate: the scan thread stopped: {emu.error!r}")
    finally:
        emu.stop()
        if link is not None:
            link.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "emulate",
        help="the simulated axis as a Modbus TCP/RTU device behind a register map",
        description="Serve the simulated axis (plant + sensor model) as a Modbus device with "
        "the registers of a map file, until SIGINT/SIGTERM. Fault injection: control "
        "registers (see pneumatic_cascade/hardware/emulator.py).",
    )
    add_map_args(p, "plant.mass_kg=3")
    p.add_argument(
        "--host", default="127.0.0.1", help="TCP address to listen on (default 127.0.0.1)"
    )
    p.add_argument(
        "--port", type=int, default=5020, help="TCP port (0: any free port; default 5020)"
    )
    p.add_argument(
        "--rtu",
        metavar="DEVICE",
        default=None,
        help="serve Modbus RTU on this serial device instead of TCP (driver.baud_rate, "
        "parity, stop_bits); 'pty': a pseudo-terminal pair, the driver's end is printed "
        "(default: TCP)",
    )
    p.add_argument(
        "--rate",
        type=_positive_float,
        metavar="HZ",
        help="scan rate of the device between reads: the plant kept current and the output "
        "watchdog checked this often; a read converts at its arrival (default 1000 Hz)",
    )
    p.add_argument(
        "--control-address",
        type=int,
        default=None,
        metavar="N",
        help="first control (fault injection) holding register (default 60000)",
    )
    p.add_argument(
        "--watchdog",
        type=_non_negative_float,
        default=None,
        metavar="S",
        help="output watchdog: no valve write for S seconds -> valve at null (default 0.04; "
        "0: off)",
    )
    p.set_defaults(func=cmd_emulate)


def _non_negative_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (x >= 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"{text!r} must be a number >= 0")
    return x
