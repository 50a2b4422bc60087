"""A starved controller: the axis as four processes (``up --no-composed``'s machinery,
:class:`pneumatic_cascade.cli.up.Runner`, default configuration), the controller process stopped
(SIGSTOP) for 0.5 s in the middle of the paper sinusoid's fastest stretch, then continued.

Checked from the bag (the recorder is its own process and keeps recording):

* the simulator keeps sampling while the controller is stopped (a stopped process can block the
  processes that write to it through Fast DDS shared-memory ports; then no watchdog acts);
* its watchdog puts the valve at null within ``simulator.command_timeout_s`` (plus a scheduling
  margin) of the last command: one watchdog trip in its diagnostics, and both chambers sealed
  (p·V^γ constant) from then on;
* the axis, held by the sealed air, moves no further than its energy allows: |y − y_d| stays
  bounded, no end-stop crash;
* after SIGCONT the controller trips (``controller.max_following_error_m``: the reference ran on)
  and latches the safe voltage until it is reset.
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time

import numpy as np
import pytest
from ros_helpers import Listener, NodeProcess, new_domain_id

from pneumatic_cascade.cli.up import REALTIME_PRIORITIES, Runner
from pneumatic_cascade.core import topics as T
from pneumatic_cascade.core.config import load_config, ros_default_paths

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: Started by the runner, in this order; the trajectory is started after them (:func:`start_axis`).
LOOP_NODES = ("bag_recorder", "plant_simulator", "cascade_controller")
#: The stimulus: the controller process stopped this long [s].
STOP_S = 0.5
#: Trajectory time [s] of the stop's middle: a zero crossing of the 2 rad/s sinusoid (|ẏ_d| at its
#: peak, 0.9 m/s) three quarters of a period after the start, past the 2 s soft start.
STOP_MID_TRAJECTORY_S = 3.0 * math.pi / 2.0
#: What a busy 2-core machine may add to the watchdog's reaction (the simulator's tick late) [s].
SCHEDULING_MARGIN_S = 0.25
#: Relative spread of p·V^γ that counts as "sealed" (the integrator's error is far below it; an
#: open valve at the commands of this motion changes it by percent within a millisecond).
SEALED_REL = 1e-4


def _seconds(ns):
    return ns * 1e-9


@pytest.fixture
def axis(tmp_path):
    domain = new_domain_id()
    lis = Listener(domain)  # before the nodes: it never joins a running axis
    lis.subscribe(T.REFERENCE)
    lis.subscribe(T.DIAGNOSTICS)
    runner = Runner(
        ros_default_paths(),
        {},
        tmp_path / "bag",
        domain,
        output=None,
        nodes=LOOP_NODES,
        realtime=True,
    )
    procs = []
    yield lis, runner, procs
    # a stopped controller would never end: continue it before the ordered stop
    for p in runner.procs:
        if p.returncode is None:
            os.kill(p.pid, signal.SIGCONT)
    for p in procs:  # the trajectory first, as runner.STOP_ORDER
        p.stop(signal.SIGINT)
    codes = runner.stop()
    lis.close()
    for p in runner.procs:
        print(f"----- {p.name} (pid {p.pid}, {codes.get(p.name)}) -----")
        print("\n".join(list(p.lines)[-15:]))
    for p in procs:
        print(f"----- {p.name} (pid {p.pid}, {p.proc.returncode}) -----")
        print(p.output()[-3000:])


def start_axis(lis, runner, procs):
    """The four processes, the trajectory once the controller has sensor samples.

    ``up`` starts the trajectory before the controller, and the trajectory starts the motion once
    the controller's ``reference`` reader is matched; on a loaded machine the controller's sensor
    readers matched seconds later (DDS discovery), and it tripped at its first sample, far behind
    a reference that had run without it. That start-up is not what this test is about."""
    assert runner.start(threading.Event(), running_timeout=0.0), "the axis did not start"
    lis.wait_diag("cascade_controller", lambda v, s: int(v["samples"]) > 100, timeout=90)
    traj = NodeProcess("trajectory_generator", runner.domain_id, param_files=ros_default_paths())
    procs.append(traj)
    try:  # the scheduling `up` gives it, where permitted
        os.sched_setscheduler(
            traj.pid, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITIES["trajectory_generator"])
        )
    except OSError:
        pass
    ctrl = runner.proc("cascade_controller")
    assert ctrl.ready.wait(90), "the controller did not report running"
    return ctrl


def test_stopped_controller_is_caught_by_the_watchdog_and_latches_the_trip(axis):
    lis, runner, procs = axis
    cfg = load_config(ros_default_paths())
    assert cfg.controller.max_following_error_m > 0.0  # test_safe_defaults.py
    ctrl = start_axis(lis, runner, procs)

    # the stop is scheduled on the trajectory's own clock (system time): a reference message says
    # when its point 0 applies (stamp) and where on the trajectory it is (time_from_start), so
    # stamp - time_from_start is the trajectory's start whatever this process's lag in reading it
    first = lis.wait_for(lambda: lis.latest("reference"), 90, "the first reference")[1]
    tfs = first.points[0].time_from_start
    t_start_ns = _stamp_ns(first) - (tfs.sec * 10**9 + tfs.nanosec)
    t_stop_traj = STOP_MID_TRAJECTORY_S - STOP_S / 2.0
    at_ns = t_start_ns + int(t_stop_traj * 1e9)
    lead_s = (at_ns - time.time_ns()) * 1e-9
    assert lead_s > 1.0, f"the first reference came {1.0 - lead_s:.2f} s too late"
    time.sleep(lead_s - 1.0)
    newest = {kv.key: kv.value for kv in lis.diag("cascade_controller").values}
    assert newest["following_error_trip"] == "-", "tripped before the stop: " + str(newest)
    t_stop_ns, t_cont_ns = stop_controller(ctrl.pid, at_ns)
    print(
        f"SIGSTOP {1e3 * (t_stop_ns - at_ns) * 1e-9:.1f} ms after its time, SIGCONT "
        f"{1e3 * (t_cont_ns - t_stop_ns) * 1e-9:.1f} ms after it"
    )
    t_cont = time.monotonic()
    # the stimulus as meant: the reference ran on far while the axis was held (near a turning
    # point it would come back to the held axis, and no trip would be due)
    lis.wait_for(lambda: _stamp_ns(lis.latest("reference")[1]) > t_cont_ns, 30, "a reference")
    travel_m = abs(reference_at(lis, t_cont_ns) - reference_at(lis, t_stop_ns))
    print(f"the reference ran {1e3 * travel_m:.1f} mm during the stop")
    assert travel_m > 2.0 * cfg.controller.max_following_error_m
    # after SIGCONT: the controller trips (documented: latched until reset) ...
    vals, st = lis.wait_diag(
        "cascade_controller",
        lambda v, s: v["following_error_trip"] != "-",
        timeout=30,
        since=t_cont,
    )
    t_tripped = time.monotonic()
    # ... and stays tripped, the valve at null, over a later window of both nodes' diagnostics
    later, st_later = lis.wait_diag("cascade_controller", timeout=30, since=t_tripped + 1.5)
    sim_later, _ = lis.wait_diag("plant_simulator", timeout=30, since=t_tripped + 1.5)
    assert later["following_error_trip"] == vals["following_error_trip"], later
    assert st_later.level == b"\x02" and "tripped" in st_later.message
    assert float(sim_later["valve_applied_v"]) == cfg.valve.null_voltage_v, sim_later
    assert not runner.failed() and procs[0].alive()
    assert procs[0].stop(signal.SIGINT) == 0
    codes = runner.stop()
    assert all(rc == 0 for rc in codes.values()), codes

    _check_bag(runner.bag_path, cfg, t_stop_ns, t_cont_ns, t_stop_traj)


#: The stimulus as its own process: one thread, no interpreter shared with this test's listener.
_STIMULUS = """
import os, signal, sys, time
pid, at_ns, stop_s = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
time.sleep(max(0.0, (at_ns - time.time_ns()) * 1e-9))
os.kill(pid, signal.SIGSTOP)
t_stop = time.time_ns()
time.sleep(stop_s)
t_cont = time.time_ns()
os.kill(pid, signal.SIGCONT)
print(t_stop, t_cont)
"""


def stop_controller(pid, at_ns):
    """The stimulus: SIGSTOP at system time ``at_ns``, SIGCONT ``STOP_S`` later, from a process
    of its own above every node's priority (where permitted); (stop, continue) system times [ns].
    Done from this test's thread beside busy processes, the stop came 0.3-1 s late (the thread
    waits on the interpreter its listener holds), at a turning point of the reference."""
    import subprocess
    import sys

    prio = max(REALTIME_PRIORITIES.values()) + 1

    def realtime():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except OSError:
            pass

    out = subprocess.run(
        [sys.executable, "-c", _STIMULUS, str(pid), str(at_ns), str(STOP_S)],
        preexec_fn=realtime,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout.split()
    return int(out[0]), int(out[1])


def _stamp_ns(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def reference_at(lis, t_ns):
    """y_d [m] at system time ``t_ns`` from the reference messages the listener holds (the
    message applying then, its point nearest ``t_ns``)."""
    msgs = lis.since("reference", 0.0)
    msg = max((m for m in msgs if _stamp_ns(m) <= t_ns), key=_stamp_ns)
    dt_ns = [
        (p.time_from_start.sec - msg.points[0].time_from_start.sec) * 10**9
        + p.time_from_start.nanosec
        - msg.points[0].time_from_start.nanosec
        for p in msg.points
    ]
    i = int(np.argmin(np.abs(_stamp_ns(msg) + np.array(dt_ns) - t_ns)))
    return msg.points[i].positions[0]


def adiabatic_constants(plant, gamma, y_m, p1_pa, p2_pa):
    """p·V^γ of each chamber (constant while no air flows: valve at null, adiabatic chambers)."""
    vol = np.array([plant.volumes(y) for y in np.atleast_1d(y_m)])
    return p1_pa * vol[:, 0] ** gamma, p2_pa * vol[:, 1] ** gamma


def reachable_interval(cfg, y_m, v_m_s, p1_pa, p2_pa, step_m=1e-5):
    """Positions [m] the piston can reach from (y, v, p1, p2) with both chambers sealed: the
    adiabatic air stores U(y) = Σ p·V/(γ − 1) = Σ C·V^(1−γ)/(γ − 1); friction and the end-stop
    damping only dissipate, the LuGre bristles store at most F_S²/(2σ0); no external force.
    Reachable: U(y) ≤ U(y0) + ½·M·v² + F_S²/(2σ0), an interval around y0 (U is convex)."""
    from pneumatic_cascade.core.plant import PneumaticAxis

    plant = PneumaticAxis(cfg)
    g = cfg.gas.heat_ratio
    (c1,), (c2,) = adiabatic_constants(plant, g, y_m, p1_pa, p2_pa)
    grid = np.arange(0.0, cfg.cylinder.stroke_m + step_m, step_m)
    vol = np.array([plant.volumes(y) for y in np.append(grid, y_m)])
    u = (c1 * vol[:, 0] ** (1.0 - g) + c2 * vol[:, 1] ** (1.0 - g)) / (g - 1.0)
    u, u0 = u[:-1], u[-1]
    f = cfg.friction
    budget = 0.5 * cfg.plant.mass_kg * v_m_s**2 + f.static_n**2 / (2.0 * f.sigma0_n_per_m)
    ok = u <= u0 + budget
    i0 = int(np.argmin(np.abs(grid - y_m)))
    lo, hi = i0, i0
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < grid.size - 1 and ok[hi + 1]:
        hi += 1
    return float(grid[lo]) - step_m, float(grid[hi]) + step_m


def _statuses(run, node):
    """``(stamp_ns, {key: value})`` of every /diagnostics status of ``node`` in the bag: by the
    publisher's stamp (the recorder, nice 10, logged them up to seconds late beside busy
    processes)."""
    return [
        (d.stamp, {kv.key: kv.value for kv in s.values})
        for _lt, d in run.diagnostics
        for s in d.status
        if s.name == node
    ]


def _check_bag(bag_path, cfg, t_stop_ns, t_cont_ns, t_stop_traj):
    from pneumatic_cascade.analysis.faults import run_faults
    from pneumatic_cascade.analysis.figures import error_series, time_origin_ns
    from pneumatic_cascade.analysis.reading import load_run
    from pneumatic_cascade.bag import open_bag

    run = load_run(bag_path)
    t0 = time_origin_ns(run)
    bag = open_bag(bag_path)

    def publish_times(contract_name):  # DDS source timestamps of the writer
        topic = run.topic_map[contract_name]
        return np.sort(
            np.array([p for _n, _l, p, _d in bag.iter_messages(topics={topic})], np.int64)
        )

    ref = run.stream(T.REFERENCE.name)
    k = int(np.searchsorted(ref.stamp_ns, t_stop_ns))
    assert 0 < k < ref.stamp_ns.size, "reference messages around the stop"
    at_stop_s = float(ref.cols["tfs"][k])
    print(f"stop at trajectory time {at_stop_s:.3f} s (meant {t_stop_traj:.3f} s)")

    pub = publish_times(T.VALVE_COMMAND.name)
    before = pub[pub <= t_stop_ns]
    assert before.size > 100, "the controller commanded before the stop"
    t_last_ns = int(before[-1])
    nxt = pub[pub > t_last_ns]
    assert nxt.size and _seconds(int(nxt[0]) - t_last_ns) >= 0.9 * STOP_S, "the stop silenced it"
    print(
        f"last command {1e3 * _seconds(t_stop_ns - t_last_ns):.1f} ms before SIGSTOP, the next "
        f"{1e3 * _seconds(int(nxt[0]) - t_cont_ns):.1f} ms after SIGCONT"
    )

    # the simulator kept its clock while the controller was stopped (else its watchdog cannot act)
    js_pub = publish_times(T.JOINT_STATES.name)
    during = js_pub[(js_pub >= t_stop_ns) & (js_pub <= t_cont_ns)]
    silent_s = _seconds(int(np.diff(np.concatenate(([t_stop_ns], during, [t_cont_ns]))).max()))
    print(f"simulator: longest gap between its samples during the stop {1e3 * silent_s:.1f} ms")
    if silent_s >= 0.5 * STOP_S:
        # known, rare (README: "Not yet safe"): the stopped process blocked every writer to it,
        # the simulator's sample clock included, so its watchdog could not act; the checks below
        # need a running simulator
        pytest.xfail(
            f"the simulator published nothing for {1e3 * silent_s:.0f} ms while the "
            "controller was stopped (its sends blocked by the stopped reader process)"
        )

    # the watchdog: one trip between the stop and the first status after SIGCONT + margin, the
    # valve at null (the watchdog's own measure) within the timeout + margin of the last command
    timeout_s = cfg.simulator.command_timeout_s
    sim = _statuses(run, "plant_simulator")
    pre = [v for st, v in sim if st <= t_stop_ns]
    post = [v for st, v in sim if st >= t_cont_ns + int(1e9 * SCHEDULING_MARGIN_S)]
    assert pre and post, "simulator diagnostics before and after the stop"
    trips = int(post[0]["watchdog_trips"]) - int(pre[-1]["watchdog_trips"])
    trip_after_s = 1e-3 * float(post[0]["watchdog_trip_after_ms"])
    print(
        f"watchdog: {trips} trip, {1e3 * trip_after_s:.1f} ms after the last command it took "
        f"(simulator.command_timeout_s = {1e3 * timeout_s:g} ms)"
    )
    assert trips == 1
    assert timeout_s <= trip_after_s <= timeout_s + SCHEDULING_MARGIN_S
    assert all(float(v["valve_applied_v"]) == cfg.valve.null_voltage_v for v in post)

    # ... and in the physics: from then on to the end of the run both chambers are sealed
    js = run.stream(T.JOINT_STATES.name)
    ts, y, v = js.stamp_ns, js.cols["y"], js.cols["v"]
    p1 = np.interp(
        ts,
        run.stream(T.CHAMBER1_PRESSURE.name).stamp_ns,
        run.stream(T.CHAMBER1_PRESSURE.name).cols["p"],
    )
    p2 = np.interp(
        ts,
        run.stream(T.CHAMBER2_PRESSURE.name).stamp_ns,
        run.stream(T.CHAMBER2_PRESSURE.name).cols["p"],
    )
    from pneumatic_cascade.core.plant import PneumaticAxis

    q1, q2 = adiabatic_constants(PneumaticAxis(cfg), cfg.gas.heat_ratio, y, p1, p2)
    sealed = ts >= t_last_ns + int(1e9 * (timeout_s + SCHEDULING_MARGIN_S))
    assert sealed.sum() > 1000
    for name, q in (("chamber 1", q1), ("chamber 2", q2)):
        spread = float(np.ptp(q[sealed]) / np.mean(q[sealed]))
        print(f"{name}: p·V^γ relative spread {spread:.1e} from timeout + margin to the end")
        assert spread < SEALED_REL, f"{name} is not sealed: the valve is not at null"
    moving = np.flatnonzero(~sealed[:-1] & (np.abs(q1[:-1] / q1[sealed][0] - 1.0) > SEALED_REL))
    i_seal = int(moving[-1]) + 1 if moving.size else 0
    print(
        f"sealed (measured) {1e3 * _seconds(int(ts[i_seal]) - t_last_ns):.1f} ms after the last "
        "command"
    )
    assert ts[i_seal] <= t_last_ns + int(1e9 * (timeout_s + SCHEDULING_MARGIN_S))

    # the excursion: the sealed axis stays within what its energy reaches (clear of the end
    # stops), so |y - y_d| is bounded by the reference's distance to that interval's far end
    y_lo, y_hi = reachable_interval(cfg, y[i_seal], v[i_seal], p1[i_seal], p2[i_seal])
    rest = ts >= ts[i_seal]
    print(
        f"axis at the seal: y {y[i_seal]:.4f} m, v {v[i_seal]:.3f} m/s; reachable "
        f"[{y_lo:.4f}, {y_hi:.4f}] m, went over [{y[rest].min():.4f}, {y[rest].max():.4f}] m"
    )
    assert 0.0 < y_lo and y_hi < cfg.cylinder.stroke_m, "the sealed axis could reach an end stop"
    assert y_lo <= y[rest].min() and y[rest].max() <= y_hi
    es = error_series(run, t0)
    te = t0 + np.rint(es["t"] * 1e9).astype(np.int64)
    err = np.abs(es["e"])
    yd = np.interp(te, ts, y) - es["e"]
    bound = np.maximum(np.abs(yd - y_lo), np.abs(yd - y_hi))
    before_stop = (te >= t_stop_ns - 10**9) & (te < t_stop_ns)
    print(f"|y - y_d| max in the second before the stop: {1e3 * err[before_stop].max():.1f} mm")
    for label, m in (
        ("during the stop", (te >= t_stop_ns) & (te <= t_cont_ns)),
        ("after it", te > t_cont_ns),
    ):
        k = int(np.argmax(err[m]))
        print(
            f"|y - y_d| max {label}: {1e3 * err[m][k]:.1f} mm (bound there "
            f"{1e3 * bound[m][k]:.1f} mm)"
        )
    after_seal = te >= ts[i_seal]
    assert np.all(err[after_seal] <= bound[after_seal] + 1e-6)

    # after SIGCONT: a following-error trip, latched to the end of the run
    f = run_faults(run, t0)
    t_cont_rel = _seconds(t_cont_ns - t0)
    assert f["tripped"], f
    assert "following error" in f["trip"]["reason"]
    print(
        f"trip {1e3 * (f['trip']['t_s'] - t_cont_rel):.1f} ms after SIGCONT: {f['trip']['reason']}"
    )
    assert t_cont_rel <= f["trip"]["t_s"] <= t_cont_rel + 5.0
    last = f["spans"][-1]
    assert last["trip"] and last["until_end"], f["spans"]
