#!/usr/bin/env python3
"""The rclpy floor of the axis' message pattern: the four nodes hollowed out, measured as bench_ros.

Each hollow node keeps what its real node does with ROS (names, types, QoS, packers, polled
subscriptions, executor, scheduling as ``up``) and drops the physics, the law, the trajectory
evaluation, the MCAP writing and the 1 Hz diagnostics: the plant's 1 kHz sample clock publishing
the three sensor messages, the controller's raw ``joint_states`` callback publishing
``valve_command`` and ``controller/state``, the trajectory's reference batches, and a recorder
that drains and drops every topic. Its CPU is what rclpy + Fast DDS cost for this contract at
1 kHz with no work at all: a lower bound for the real system. Variants: ``--sensor-messages 1``
(joint_states only), ``--no-state``, ``--one-process`` (one EventsExecutor).

Prints ``name: value`` lines: CPU per process and in all, controller timer period, command period
and latency as sent and as the plant receives them (``*_received_*``), commands per sample, steal
and idle, and the Python speed index (definitions as in ``bench_ros.py``).

    .venv/bin/python scripts/bench_floor.py [--duration 10] [--sensor-messages 1|3] [--no-state]
                                            [--one-process] [--no-realtime]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pneumatic_cascade.bench.load import start_load, stop_load  # noqa: E402
from pneumatic_cascade.bench.machine_speed import SpeedSampler  # noqa: E402
from pneumatic_cascade.cli.up import (  # noqa: E402
    REALTIME_PRIORITIES,
    RECORDER_NICE,
    _preexec,
    default_domain_id,
    process_cpu_seconds,
    process_schedstat,
)

ROLES = ("plant_simulator", "cascade_controller", "trajectory_generator", "bag_recorder")


def _rates():
    """(control rate [Hz], reference batch every K ticks, N points per batch) of the project's
    ROS configuration (config/*.yaml), so the hollow pattern follows it."""
    from pneumatic_cascade.core.config import load_config, ros_default_paths

    cfg = load_config(ros_default_paths())
    return (
        cfg.controller.control_rate_hz,
        cfg.trajectory.publish_every_ticks,
        cfg.trajectory.preview_points,
    )


def _pct(vals, q):
    """Percentile ``q`` (0..1) of ``vals`` by the package's one definition
    (:func:`pneumatic_cascade.analysis.figures.percentiles`: linear interpolation)."""
    from pneumatic_cascade.analysis.figures import percentiles

    key = {0.5: "p50", 0.9: "p90", 0.99: "p99", 0.999: "p99.9"}[q]
    return percentiles(vals)[key]


# ------------------------------------------------------------------------------ hollow nodes
def _nodes(roles, sensor_messages: int, state: bool):
    """The hollow nodes of ``roles`` (created in this process) and a function giving their
    figures as a dict."""
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import FluidPressure, JointState
    from trajectory_msgs.msg import JointTrajectory

    from pneumatic_cascade.bag.cdr import (
        fluid_pressure_packer,
        joint_state_packer,
        joint_trajectory_point_packer,
        read_joint_state,
    )
    from pneumatic_cascade.core.controller import SIGNAL_NAMES
    from pneumatic_cascade.core.topics import (
        ALL_TOPICS,
        AXIS_JOINT,
        CHAMBER1_PRESSURE,
        CHAMBER2_PRESSURE,
        CONTROLLER_STATE,
        JOINT_STATES,
        REFERENCE,
        VALVE_COMMAND,
        qos_profile,
    )
    from pneumatic_cascade.nodes.bag_recorder import MIN_DEPTH, POLL_PERIOD_S, message_class
    from pneumatic_cascade.runtime.clock import steady_clock
    from pneumatic_cascade.runtime.steady_loop import SteadyLoop
    from pneumatic_cascade.runtime.subscriptions import PolledSubscription, rcl_subscription

    rate_hz, batch_ticks, preview_points = _rates()
    period = 1.0 / rate_hz
    period_ns = int(round(1e9 / rate_hz))
    figures = {}
    nodes = []

    if "plant_simulator" in roles:
        n = Node("plant_simulator")
        pack_js = joint_state_packer([AXIS_JOINT], 1, 1, 1)
        pack_fp = fluid_pressure_packer()
        pub_js = n.create_publisher(JointState, JOINT_STATES.name, qos_profile(JOINT_STATES))
        pub_p1 = n.create_publisher(
            FluidPressure, CHAMBER1_PRESSURE.name, qos_profile(CHAMBER1_PRESSURE)
        )
        pub_p2 = n.create_publisher(
            FluidPressure, CHAMBER2_PRESSURE.name, qos_profile(CHAMBER2_PRESSURE)
        )
        cmd = PolledSubscription(n, JointState, VALVE_COMMAND.name, qos_profile(VALVE_COMMAND))
        lat = figures.setdefault("latency_received_ms", [])
        rx = figures.setdefault("command_rx_ns", [])
        three = sensor_messages == 3

        def plant_tick():
            while True:
                got = cmd.take_timed()
                if got is None:
                    break
                stamp = read_joint_state(got[0])[0]
                if len(lat) < 200_000:
                    lat.append((got[1] - stamp) * 1e-6)
                    rx.append(got[1])
            sec, nsec = divmod(time.time_ns(), 1_000_000_000)
            if three:
                pub_p1.publish(pack_fp(sec, nsec, 3e5, 0.0))
                pub_p2.publish(pack_fp(sec, nsec, 3e5, 0.0))
            pub_js.publish(pack_js(sec, nsec, 0.1, 0.0, 0.0))

        if len(roles) == 1:  # its own process: the sample clock thread, as the node
            n.sample_clock = SteadyLoop(period, plant_tick, name="plant_loop")
        else:  # the container keeps the rclpy timer, as the node there
            n.create_timer(period, plant_tick, clock=steady_clock())
        nodes.append(n)

    if "cascade_controller" in roles:
        n = Node("cascade_controller")
        pack_cmd = joint_state_packer(["valve"], 1)
        pack_state = joint_state_packer(SIGNAL_NAMES, len(SIGNAL_NAMES))
        zeros = (0.0,) * len(SIGNAL_NAMES)
        pub_cmd = n.create_publisher(JointState, VALVE_COMMAND.name, qos_profile(VALVE_COMMAND))
        pub_state = n.create_publisher(
            JointState, CONTROLLER_STATE.name, qos_profile(CONTROLLER_STATE)
        )
        polled = [PolledSubscription(n, JointTrajectory, REFERENCE.name, qos_profile(REFERENCE))]
        if sensor_messages == 3:
            polled += [
                PolledSubscription(n, FluidPressure, t.name, qos_profile(t))
                for t in (CHAMBER1_PRESSURE, CHAMBER2_PRESSURE)
            ]
        takes = [p.take for p in polled]
        per = figures.setdefault("period_ms", [])
        sent = figures.setdefault("command_sent_ns", [])
        lat_sent = figures.setdefault("latency_ms", [])
        counts = figures.setdefault("controller_counts", [0, 0])  # samples, ticks
        last = [time.monotonic_ns()]

        def on_joint_states(data):
            for take in takes:
                while take() is not None:
                    pass
            stamp = read_joint_state(data)[0]
            sec, nsec = divmod(stamp, 1_000_000_000)
            t = time.time_ns()
            pub_cmd.publish(pack_cmd(sec, nsec, 5.0))
            if len(sent) < 200_000:
                sent.append(t)
                lat_sent.append((t - stamp) * 1e-6)
            if state:
                pub_state.publish(pack_state(sec, nsec, *zeros))
            counts[0] += 1

        def controller_tick():
            t = time.monotonic_ns()
            if len(per) < 200_000:
                per.append((t - last[0]) * 1e-6)
            last[0] = t
            counts[1] += 1

        n.create_subscription(
            JointState, JOINT_STATES.name, on_joint_states, qos_profile(JOINT_STATES), raw=True
        )
        n.create_timer(period, controller_tick, clock=steady_clock())
        nodes.append(n)

    if "trajectory_generator" in roles:
        n = Node("trajectory_generator")
        pack = joint_trajectory_point_packer([AXIS_JOINT], 1, 1, 1, 1, n_points=preview_points)
        pub = n.create_publisher(JointTrajectory, REFERENCE.name, qos_profile(REFERENCE))
        js = PolledSubscription(n, JointState, JOINT_STATES.name, qos_profile(JOINT_STATES))
        figures["trajectory_polled"] = js.polled
        args = []
        for i in range(preview_points):
            args += [0.1, 0.0, 0.0, 0.0, *divmod(i * period_ns, 1_000_000_000)]

        def trajectory_tick():
            sec, nsec = divmod(time.time_ns(), 1_000_000_000)
            pub.publish(pack(sec, nsec, *args))

        n.create_timer(batch_ticks * period, trajectory_tick, clock=steady_clock())
        nodes.append(n)

    if "bag_recorder" in roles:
        n = Node("bag_recorder")
        takers = []
        for topic in ALL_TOPICS:
            c = qos_profile(topic)
            qos = QoSProfile(
                history=c.history,
                depth=max(topic.depth, MIN_DEPTH),
                reliability=c.reliability,
                durability=c.durability,
            )
            cls = message_class(topic.msg_type)
            takers.append((rcl_subscription(n, cls, topic.name, qos).take_message, cls))
        got_count = figures.setdefault("recorder_messages", [0])

        def drain():
            k = 0
            for take, cls in takers:
                while take(cls, True) is not None:
                    k += 1
            got_count[0] += k

        n.create_timer(POLL_PERIOD_S, drain, clock=steady_clock())
        nodes.append(n)

    def report():
        out = {}
        if "period_ms" in figures:
            per = figures["period_ms"][1000:]  # the first second: start-up
            out.update(
                period_p50_ms=_pct(per, 0.5),
                period_p99_ms=_pct(per, 0.99),
                period_max_ms=max(per) if per else float("nan"),
                controller_samples=figures["controller_counts"][0],
                controller_ticks=figures["controller_counts"][1],
            )
        if "command_sent_ns" in figures:
            # as sent: the controller's clock at each publish (the first second: start-up)
            s = sorted(figures["command_sent_ns"][1000:])
            cper = [(b - a) * 1e-6 for a, b in zip(s, s[1:])]
            lat = figures["latency_ms"][1000:]
            out.update(
                command_period_p50_ms=_pct(cper, 0.5),
                command_period_p99_ms=_pct(cper, 0.99),
                latency_p50_ms=_pct(lat, 0.5),
                latency_p99_ms=_pct(lat, 0.99),
            )
        if "latency_received_ms" in figures:
            lat = figures["latency_received_ms"][1000:]
            out.update(
                latency_received_p50_ms=_pct(lat, 0.5),
                latency_received_p99_ms=_pct(lat, 0.99),
                commands=len(figures["latency_received_ms"]),
            )
            # the command period as the (hollow) plant receives the commands: DDS reception
            # times, so the floor of the real system's command-period jitter
            r = sorted(figures["command_rx_ns"][1000:])
            cper = [(b - a) * 1e-6 for a, b in zip(r, r[1:])]
            out.update(
                command_period_received_p50_ms=_pct(cper, 0.5),
                command_period_received_p99_ms=_pct(cper, 0.99),
            )
        if "recorder_messages" in figures:
            out["recorder_messages"] = figures["recorder_messages"][0]
        return out

    return nodes, report


def _child(roles, sensor_messages: int, state: bool) -> int:
    """Run the hollow ``roles`` until SIGTERM, then print their figures as one JSON line."""
    import rclpy
    from rclpy.experimental.events_executor import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    from pneumatic_cascade.runtime.process import install_stop_handlers

    stop = install_stop_handlers()  # as the real nodes' main()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    nodes, report = _nodes(roles, sensor_messages, state)
    ex = EventsExecutor()
    for n in nodes:
        ex.add_node(n)
    print("ready", flush=True)
    while not stop.done() and rclpy.ok():
        ex.spin_until_future_complete(stop, timeout_sec=3600.0)
    for n in nodes:
        loop = getattr(n, "sample_clock", None)
        if loop is not None:
            loop.join()
    print(json.dumps(report()), flush=True)
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown()
    return 0


def _proc_stat():
    with open("/proc/stat") as f:
        return [int(x) for x in f.readline().split()[1:]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="measured seconds (default 10)")
    ap.add_argument(
        "--warmup", type=float, default=3.0, help="seconds before measuring (default 3)"
    )
    ap.add_argument("--sensor-messages", type=int, choices=(1, 3), default=3)
    ap.add_argument(
        "--state",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="publish controller/state (default on)",
    )
    ap.add_argument(
        "--one-process",
        action="store_true",
        help="all four hollow nodes in one process (one EventsExecutor)",
    )
    ap.add_argument(
        "--realtime",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="SCHED_FIFO as `up` where permitted (default on)",
    )
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument(
        "--load", type=int, default=0, help="busy-loop processes from the start on (default 0)"
    )
    ap.add_argument("--role", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role is not None:
        return _child(a.role.split(","), a.sensor_messages, a.state)

    env = dict(
        os.environ,
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_DOMAIN_ID=str(
            a.domain_id if a.domain_id is not None else 120 + default_domain_id() % 90
        ),
    )
    groups = [ROLES] if a.one_process else [(r,) for r in ROLES]
    procs = []
    for g in groups:
        prio = max(REALTIME_PRIORITIES.get(r, 0) for r in g) if a.realtime else 0
        nice = RECORDER_NICE if g == ("bag_recorder",) else 0
        cmd = [
            sys.executable,
            __file__,
            "--role",
            ",".join(g),
            "--sensor-messages",
            str(a.sensor_messages),
            "--state" if a.state else "--no-state",
        ]
        procs.append(
            (
                ",".join(g),
                subprocess.Popen(
                    cmd, env=env, stdout=subprocess.PIPE, text=True, preexec_fn=_preexec(nice, prio)
                ),
            )
        )
    load = []
    try:
        for name, p in procs:
            if p.stdout.readline().strip() != "ready":
                print(f"# {name} did not start", file=sys.stderr)
                return 1
        if a.load:
            load = start_load(a.load, a.warmup + a.duration + 5.0)
        time.sleep(a.warmup)
        t0, s0 = time.monotonic(), _proc_stat()
        speed = SpeedSampler().start()
        c0 = {name: process_cpu_seconds(p.pid) for name, p in procs}
        r0 = {name: (process_schedstat(p.pid) or (0.0, 0))[1] for name, p in procs}
        time.sleep(a.duration)
        t1, s1 = time.monotonic(), _proc_stat()
        sp = speed.stop()
        c1 = {name: process_cpu_seconds(p.pid) for name, p in procs}
        r1 = {name: (process_schedstat(p.pid) or (0.0, 0))[1] for name, p in procs}
        rt = [name for name, p in procs if os.sched_getscheduler(p.pid) == os.SCHED_FIFO]
    finally:
        stop_load(load)
        for _name, p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
    figures = {}
    for name, p in procs:
        try:
            out, _ = p.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        if lines:
            figures.update(json.loads(lines[-1]))
    dt = t1 - t0
    print(f"load_processes: {a.load}")
    print(
        f"variant: {'one process' if a.one_process else 'four processes'}, "
        f"{a.sensor_messages} sensor message(s) per sample, "
        f"controller/state {'on' if a.state else 'off'}"
    )
    print("scheduling: " + ("SCHED_FIFO " + ", ".join(rt) if rt else "normal (SCHED_OTHER)"))
    total = 0.0
    rate_hz = _rates()[0]
    for name, _p in procs:
        if c0[name] is None or c1[name] is None:
            print(f"cpu_{name}_percent: n/a (exited)")
            continue
        pct = 100.0 * (c1[name] - c0[name]) / dt
        total += pct
        print(f"cpu_{name.replace(',', '+')}_percent: {pct:.1f}")
        # threads scheduled in per control period: the wake-ups the tick costs
        per_tick = (r1[name] - r0[name]) / (dt * rate_hz)
        print(f"wakeups_{name.replace(',', '+')}_per_tick: {per_tick:.2f}")
    print(f"cpu_total_percent: {total:.1f}  (real system's goal: < 60 of one core)")
    for k, v in figures.items():
        print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")
    d = [y - x for x, y in zip(s0, s1)]
    ticks = sum(d[:8]) or 1
    print(f"machine_steal_percent: {100.0 * d[7] / ticks:.1f}")
    print(f"machine_idle_percent: {100.0 * (d[3] + d[4]) / ticks:.1f}")
    print(f"machine_python_mops_p10_p50_p90: {sp['p10']:.1f} / {sp['p50']:.1f} / {sp['p90']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
