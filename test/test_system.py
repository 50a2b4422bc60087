"""The whole system: the four nodes as separate processes over DDS (localhost, a private domain).

* 10 s of the paper scenario (the default configuration) through ``pneumatic-cascade up`` (and
  ``up --composed``, the four nodes in one process): at
  least 99.5 % of the control ticks produced a command, and the steady-state peak tracking error
  (controller/state y_err in t in [2 s, 2 s + 2 periods] of trajectory time) is within 25 % of the
  offline simulation of the same configuration (same window).
* kill -9 of the recorder in a running system: the bag (no metadata.yaml, no summary) reads up to
  the last complete chunk, with no damaged chunk, and loses no more than the open chunk.
* Ctrl-C (SIGINT to the runner's process group, as a terminal sends it) ends ``up`` with exit code
  0, a closed bag and no process left; so does SIGKILL of the runner (its children get SIGTERM).

These need CPU: on a loaded (or CPU-stolen) machine the 1 kHz loops miss ticks. The regression test
measures the machine's steal time in every run and tells a stolen machine from a broken loop (see
its docstring); the acceptance test does not.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from ros_helpers import REPO
from ros_helpers import group_alive as _group_alive
from ros_helpers import new_domain_id as domain_id
from ros_helpers import process_alive as _alive
from ros_helpers import ros_env as env

from pneumatic_cascade.analysis.summary import format_summary, summarize_run
from pneumatic_cascade.bag import open_bag
from pneumatic_cascade.cli import up as R
from pneumatic_cascade.core.config import load_config, ros_default_paths

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _steal() -> list:
    with open("/proc/stat") as f:
        return [int(x) for x in f.readline().split()[1:]]


#: Machine CPU steal (share of all CPU time, /proc/stat) above which a run does not measure the
#: loop: under such steal the 1 kHz loop misses ticks and the controller may trip on its following
#: error (docs/performance.md).
STEAL_LIMIT_PERCENT = 3.0
#: Wall-clock budget of the regression test's repeats (each run takes 20-40 s).
REPEAT_BUDGET_S = 600.0


def _paper_run(tmp_path, extra=()):
    """`pneumatic-cascade up --duration 10 [extra]` (default ROS config), its bag summary, and the
    offline simulation of the same config. Returns (summary, ros_peak, offline_peak,
    steal_percent, text).
    Asserts what must hold on any machine: ``up`` exits 0 (3 over a tripped axis) and leaves a
    complete bag."""
    from pneumatic_cascade.core.simulation import simulate, steady_window

    tmp_path.mkdir(parents=True, exist_ok=True)
    bag = tmp_path / "bag"
    dom = domain_id()
    s0 = _steal()
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "pneumatic_cascade.cli",
            "up",
            "--duration",
            "10",
            "--bag",
            str(bag),
            "--domain-id",
            str(dom),
            "--quiet",
            *extra,
        ],
        cwd=str(REPO),
        env=env(dom),
        capture_output=True,
        text=True,
        timeout=300,
    )
    s1 = _steal()
    d = [b - a for a, b in zip(s0, s1)]
    steal = 100.0 * d[7] / max(1, sum(d[:8]))
    idle = 100.0 * d[3] / max(1, sum(d[:8]))
    assert p.returncode in (0, 3), p.stdout + p.stderr
    s = summarize_run(bag)
    # exit 3 (runner.EXIT_TRIPPED) only for an axis that ended tripped: it failed safe
    assert p.returncode == (3 if s["faults"]["tripped"] else 0), p.stdout + p.stderr
    cfg = load_config(ros_default_paths())
    off = simulate(cfg).metrics(steady_window(cfg))["peak_error_m"]
    ros = s["peak_error_m"]
    text = (
        format_summary(s) + f"\n(machine CPU steal during the run: {steal:.1f} %, idle "
        f"{idle:.0f} %; the four nodes alone leave about 45 % idle)"
        f"\npeak error ROS {ros * 1e3:.3f} mm vs offline {off * 1e3:.3f} mm (same config)"
    )
    print(text)
    assert s["bag_complete"], text
    return s, ros, off, steal, text


def _failed_safe(s) -> bool:
    """A run that lost its tracking left the axis safe: its error stayed under the following-error
    limit, or the controller latched the safe voltage for it (its last diagnostics say so)."""
    limit = load_config(ros_default_paths()).controller.max_following_error_m
    ctrl = next((d for name, d in s["diagnostics"].items() if "cascade_controller" in name), {})
    tripped = ctrl.get("following_error_trip", "-") not in ("-", "")
    return tripped or (limit > 0 and s["peak_error_m"] <= limit)


@pytest.mark.parametrize("extra", [("--no-composed",), ()], ids=["four_processes", "composed"])
def test_paper_scenario_over_dds(tmp_path, extra):
    """Four nodes over DDS for 10 s of the paper scenario track the reference like the offline loop,
    as four processes and as one (``up --composed``: the same nodes on one executor).

    The peak-error criterion (within 25 % of the offline run) with a looser tick bound (95 %);
    the strict tick figure is test_acceptance_* below (figures: docs/performance.md).

    On a shared VM, periods of heavy CPU steal (host contention) let no 1 kHz loop keep its
    ticks. So: a run that misses the bounds is repeated; up to 3 runs on a
    quiet machine (steal <= STEAL_LIMIT_PERCENT) must give one within the bounds, else the test
    fails. A run under steal is not a measurement of the loop, but it must still have failed *safe*
    (:func:`_failed_safe`), else the test fails. If the repeat budget ends with no quiet run, the
    test is skipped and says so with every run's figures: the tracking claim was not checked."""
    texts = []
    quiet_runs = 0
    end = time.monotonic() + REPEAT_BUDGET_S
    attempt = 0
    while quiet_runs < 3 and (attempt == 0 or time.monotonic() < end):
        s, ros, off, steal, text = _paper_run(tmp_path / f"run{attempt}", extra)
        attempt += 1
        texts.append(text)
        if s["window_covered"] and s["ticks_fraction"] >= 0.95 and abs(ros - off) <= 0.25 * off:
            return
        if steal <= STEAL_LIMIT_PERCENT:
            quiet_runs += 1
        else:
            assert _failed_safe(s), (
                "a run under CPU steal lost its tracking without the following-error trip:\n" + text
            )
    runs = "\n\n".join(texts)
    if quiet_runs:
        pytest.fail(
            f"no run within the regression bounds ({quiet_runs} on a quiet machine):\n\n" + runs
        )
    pytest.skip(
        f"tracking not checked: CPU steal above {STEAL_LIMIT_PERCENT} % in all {attempt} "
        f"runs (each failed safe):\n\n" + runs
    )


@pytest.mark.acceptance
def test_acceptance_paper_scenario_matches_offline(tmp_path):
    """Acceptance: >= 99.5 % of the ticks, peak error within 25 % of the offline run, in one run
    (figures: docs/performance.md). One run, no repeat: the host's CPU steal fails it, so it is
    left out of `make test`: `pytest -m acceptance`."""
    s, ros, off, _steal_percent, text = _paper_run(tmp_path)
    assert s["window_covered"], text
    assert s["ticks_fraction"] >= 0.995, text
    assert abs(ros - off) <= 0.25 * off, text


def test_kill9_recorder_leaves_a_readable_bag(tmp_path):
    bag = tmp_path / "bag"
    dom = domain_id()
    run = R.Runner(ros_default_paths(), {}, bag, dom, output=None, log=lambda m: None)
    stop = threading.Event()
    try:
        assert run.start(stop), [list(p.lines) for p in run.procs]
        run.run(3.0, stop)
        rec = run.proc("bag_recorder")
        t_kill = time.time_ns()
        os.kill(rec.pid, signal.SIGKILL)
        rec.popen.wait(10)
    finally:
        codes = run.stop()
    assert codes["bag_recorder"] == -signal.SIGKILL
    assert not run.group_alive()

    assert not (bag / "metadata.yaml").exists()
    b = open_bag(bag)
    assert b.truncated and not b.has_summary
    sizes = []
    last = 0
    for _topic, log_ns, _pub, data in b.iter_messages():
        sizes.append((log_ns, 31 + len(data)))
        last = max(last, log_ns)
    rep = b.report
    assert rep.bad_chunks == 0 and rep.chunks >= 10, rep
    assert rep.bytes_read == rep.bytes_total, (
        "every chunk is written whole: the file ends at a record boundary"
    )
    assert rep.messages > 5000, rep
    # the lost tail is at most the open chunk: the time it takes the recorded streams to fill one
    # chunk (their byte rate over the last recovered second), plus the kill's own latency
    chunk = load_config(ros_default_paths()).recorder.chunk_size_bytes
    tail = [n for t, n in sizes if t > last - 1_000_000_000]
    rate = sum(tail) / 1.0  # bytes per second
    lost_s = (t_kill - last) * 1e-9
    assert lost_s <= chunk / rate + 0.25, (lost_s, chunk / rate)


def _start_up(tmp_path, extra=()):
    bag = tmp_path / "bag"
    dom = domain_id()
    log = open(tmp_path / "up.log", "w+")
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pneumatic_cascade.cli",
            "up",
            "--bag",
            str(bag),
            "--domain-id",
            str(dom),
            "--no-composed",
            *extra,
        ],
        cwd=str(REPO),
        env=env(dom),
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    end = time.monotonic() + 120
    text = ""
    while time.monotonic() < end:
        text = Path(log.name).read_text()
        if "running until Ctrl-C" in text:
            break
        assert p.poll() is None, text
        time.sleep(0.1)
    else:
        p.kill()
        raise AssertionError("up did not start:\n" + text)
    pids = {m.group(1): int(m.group(2)) for m in re.finditer(r"started (\w+) \(pid (\d+)\)", text)}
    assert list(pids) == list(R.NODES)
    return p, log, pids, bag


def test_ctrl_c_leaves_no_process(tmp_path):
    p, log, pids, bag = _start_up(tmp_path, ["--quiet"])
    time.sleep(2.0)
    os.killpg(p.pid, signal.SIGINT)  # what a terminal does: the foreground group
    try:
        rc = p.wait(90)
    finally:
        if p.poll() is None:
            p.kill()
    text = Path(log.name).read_text()
    assert rc == 0, text
    assert "SIGINT received: stopping" in text
    for name in R.NODES:
        assert f"{name}: exit code 0 (after SIGINT)" in text, text
    assert not any(_alive(pid) for pid in pids.values()), text
    assert not _group_alive(pids["bag_recorder"])
    assert (bag / "metadata.yaml").is_file()
    assert open_bag(bag).has_summary


def test_sigkill_of_the_runner_leaves_no_process(tmp_path):
    p, log, pids, _bag = _start_up(tmp_path, ["--quiet"])
    os.kill(p.pid, signal.SIGKILL)  # no ordered stop possible: PR_SET_PDEATHSIG
    p.wait(10)
    end = time.monotonic() + 60
    while time.monotonic() < end and any(_alive(pid) for pid in pids.values()):
        time.sleep(0.1)
    left = [name for name, pid in pids.items() if _alive(pid)]
    for pid in pids.values():
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)
    assert not left, f"still running after the runner was killed: {left}"
