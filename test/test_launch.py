"""Static checks of launch/axis.launch.py, without the ``launch`` package.

The launch file is parsed with ``ast`` only: every executable it names must be a console script of
setup.py, every params file it names must exist in config/, and it must mirror what
``pneumatic-cascade up`` starts (same executables in the same order, same default params files)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from ros_helpers import REPO

LAUNCH = REPO / "launch" / "axis.launch.py"


def _module_constants(tree: ast.Module) -> dict:
    """Module-level ``NAME = <literal>`` assignments."""
    out = {}
    for node in tree.body:
        if (
            isinstance(node, ast.Assign)
            and len(node.targets) == 1
            and isinstance(node.targets[0], ast.Name)
        ):
            try:
                out[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return out


def _calls(tree, func_name: str):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = (
                f.id
                if isinstance(f, ast.Name)
                else f.attr
                if isinstance(f, ast.Attribute)
                else None
            )
            if name == func_name:
                yield node


def _kwarg(call: ast.Call, name: str):
    for kw in call.keywords:
        if kw.arg == name:
            return kw.value
    return None


def console_scripts() -> dict:
    """``{script: "module:func"}`` of setup.py, read from its AST (setup() is not run)."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for call in _calls(tree, "setup"):
        eps = _kwarg(call, "entry_points")
        if eps is None:
            continue
        value = ast.literal_eval(eps)
        return dict(s.replace(" ", "").split("=", 1) for s in value["console_scripts"])
    raise AssertionError("setup.py has no entry_points")


@pytest.fixture(scope="module")
def launch_tree():
    return ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))


def named_executables(tree) -> list:
    """Executables of every ``Node(...)``: literal ``executable=`` values, or the names a loop
    variable takes from a module-level tuple (``for exe in EXECUTABLES[...]``)."""
    consts = _module_constants(tree)
    loops = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.For) and isinstance(node.target, ast.Name):
            it = node.iter
            base = it.value if isinstance(it, ast.Subscript) else it
            if isinstance(base, ast.Name) and base.id in consts:
                seq = list(consts[base.id])
                if isinstance(it, ast.Subscript):
                    sl = it.slice
                    assert isinstance(sl, ast.Slice), "only slices of the executable tuple"
                    bound = [
                        None if b is None else ast.literal_eval(b)
                        for b in (sl.lower, sl.upper, sl.step)
                    ]
                    seq = seq[slice(*bound)]
                loops[node.target.id] = list(seq)
    out = []
    for call in _calls(tree, "Node"):
        value = _kwarg(call, "executable")
        assert value is not None, f"Node(...) at line {call.lineno} names no executable"
        if isinstance(value, ast.Constant):
            out.append(value.value)
        elif isinstance(value, ast.Name) and value.id in loops:
            out.extend(loops[value.id])
        else:
            raise AssertionError(
                f"cannot resolve executable at line {call.lineno}: {ast.dump(value)}"
            )
    return out


def test_launch_file_parses_and_declares_namespace(launch_tree):
    names = [n.name for n in launch_tree.body if isinstance(n, ast.FunctionDef)]
    assert "generate_launch_description" in names
    declared = [
        c.args[0].value
        for c in _calls(launch_tree, "DeclareLaunchArgument")
        if c.args and isinstance(c.args[0], ast.Constant)
    ]
    assert "namespace" in declared
    for call in _calls(launch_tree, "Node"):
        assert _kwarg(call, "namespace") is not None, f"Node at line {call.lineno} has no namespace"
        pkg = _kwarg(call, "package")
        consts = _module_constants(launch_tree)
        value = pkg.value if isinstance(pkg, ast.Constant) else consts.get(getattr(pkg, "id", None))
        assert value == "pneumatic_cascade"


def test_every_executable_is_a_console_script(launch_tree):
    scripts = console_scripts()
    exes = named_executables(launch_tree)
    assert exes, "the launch file names no executable"
    for exe in exes:
        assert exe in scripts, f"launch names {exe!r}, which is not a console script of setup.py"
        module = scripts[exe].split(":")[0]
        assert (REPO / (module.replace(".", "/") + ".py")).is_file(), (
            f"{exe}: module {module} missing"
        )


def test_launch_mirrors_up(launch_tree):
    from pneumatic_cascade.cli.up import DEFAULT_MAP, HARDWARE_NODES, NODES
    from pneumatic_cascade.core.config import ROS_FILES

    exes = list(dict.fromkeys(named_executables(launch_tree)))
    driver = HARDWARE_NODES["modbus"]
    sim = [e for e in exes if e != driver]
    assert sim == list(NODES), "same start order as `up`"
    hw = [e for e in exes if e != "plant_simulator"]
    # (the driver's Node is appended right after the simulator's inside the loop)
    assert sorted(hw) == sorted(driver if n == "plant_simulator" else n for n in NODES)
    consts = _module_constants(launch_tree)
    assert tuple(consts["CONFIG_FILES"]) == tuple(ROS_FILES)
    assert consts["DRIVER"] == driver and consts["DEFAULT_MAP"] == DEFAULT_MAP


def test_every_config_file_exists(launch_tree):
    consts = _module_constants(launch_tree)
    named = set(consts.get("CONFIG_FILES", ()))
    for node in ast.walk(launch_tree):
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and node.value.endswith(".yaml")
        ):
            named.add(node.value)
    assert named, "the launch file names no params file"
    for name in named:
        assert (REPO / "config" / Path(name).name).is_file(), f"config/{name} does not exist"


def test_launch_file_is_installed():
    """setup.py installs launch/*.py into share/pneumatic_cascade/launch."""
    text = (REPO / "setup.py").read_text()
    assert 'glob("launch/*.py")' in text or "glob('launch/*.py')" in text


def test_launch_scheduling_mirrors_up(launch_tree):
    """``realtime:=true`` gives the control-loop nodes the SCHED_FIFO priorities of ``up
    --realtime``; the recorder gets the niceness ``up`` gives it; every node has a prefix."""
    from pneumatic_cascade.cli import up as runner

    consts = _module_constants(launch_tree)
    assert consts["REALTIME_PRIORITIES"] == runner.REALTIME_PRIORITIES
    hardware = {runner.HARDWARE_NODES["modbus"], runner.EMULATOR}
    assert set(consts["REALTIME_PRIORITIES"]) == set(runner.NODES) - {"bag_recorder"} | hardware
    assert consts["RECORDER_NICE"] == runner.RECORDER_NICE
    declared = [
        c.args[0].value
        for c in _calls(launch_tree, "DeclareLaunchArgument")
        if c.args and isinstance(c.args[0], ast.Constant)
    ]
    assert "realtime" in declared
    for call in _calls(launch_tree, "Node"):
        assert _kwarg(call, "prefix") is not None, f"Node at line {call.lineno} has no prefix"


def test_realtime_prefix_expression_evaluates_as_launch_would(launch_tree):
    """The prefix PythonExpression, with the launch argument substituted as launch does (string
    concatenation, then eval), gives ``chrt -f N`` for true and an empty prefix for false."""
    exprs = [
        c
        for c in _calls(launch_tree, "PythonExpression")
        if isinstance(c.args[0], ast.List) and len(c.args[0].elts) == 3
    ]
    prefix = [e for e in exprs if isinstance(e.args[0].elts[0], ast.JoinedStr)]
    assert len(prefix) == 1, "one prefix expression (_rt_prefix), for every control node"
    first, _arg, last = prefix[0].args[0].elts
    consts = _module_constants(launch_tree)
    for exe, prio in consts["REALTIME_PRIORITIES"].items():
        head = eval(
            compile(ast.Expression(first), "<launch>", "eval"),
            {"REALTIME_PRIORITIES": consts["REALTIME_PRIORITIES"], "name": exe},
        )
        tail = ast.literal_eval(last)
        assert eval(head + "true" + tail) == f"chrt -f {prio}"
        assert eval(head + "True" + tail) == f"chrt -f {prio}"
        assert eval(head + "false" + tail) == ""


# ------------------------------------------------------------------ launch/axis_composed.launch.py
COMPOSED = REPO / "launch" / "axis_composed.launch.py"


@pytest.fixture(scope="module")
def composed_tree():
    return ast.parse(COMPOSED.read_text(), filename=str(COMPOSED))


def test_composed_launch_mirrors_up_composed(composed_tree):
    """The one executable of ``up --composed`` (a console script whose module exists), the same
    params files as axis.launch.py and ``up``, a namespace and a realtime prefix on every Node,
    and the container's SCHED_FIFO priority."""
    from pneumatic_cascade.cli import up as runner
    from pneumatic_cascade.core.config import ROS_FILES

    consts = _module_constants(composed_tree)
    assert consts["EXECUTABLE"] == runner.CONTAINER
    scripts = console_scripts()
    assert runner.CONTAINER in scripts
    module = scripts[runner.CONTAINER].split(":")[0]
    assert (REPO / (module.replace(".", "/") + ".py")).is_file()
    assert tuple(consts["CONFIG_FILES"]) == tuple(ROS_FILES)
    assert consts["CONTAINER_PRIORITY"] == runner.CONTAINER_PRIORITY
    nodes = list(_calls(composed_tree, "Node"))
    assert len(nodes) == 2, "one Node per bag case (default path / bag:=...)"
    for call in nodes:
        exe = _kwarg(call, "executable")
        assert isinstance(exe, ast.Name) and exe.id == "EXECUTABLE"
        for kw in ("namespace", "prefix", "parameters", "condition"):
            assert _kwarg(call, kw) is not None, f"Node at line {call.lineno} has no {kw}"
    declared = [c.args[0].value for c in _calls(composed_tree, "DeclareLaunchArgument")]
    want = ["namespace", "bag", "realtime", "hardware", "map", "device", "emulate", "model"]
    assert sorted(declared) == sorted(want)
    assert consts["DEFAULT_MAP"] == runner.DEFAULT_MAP
    assert (REPO / "config" / consts["DEFAULT_DEVICE"]).is_file()
    assert (REPO / "config" / consts["DEFAULT_MODEL"]).is_file()


def test_composed_realtime_prefix_evaluates_as_launch_would(composed_tree):
    expr = [
        c
        for c in _calls(composed_tree, "PythonExpression")
        if isinstance(c.args[0], ast.List) and isinstance(c.args[0].elts[0], ast.JoinedStr)
    ]
    assert len(expr) == 1
    first, _arg, last = expr[0].args[0].elts
    consts = _module_constants(composed_tree)
    head = eval(compile(ast.Expression(first), "<launch>", "eval"), consts)
    tail = ast.literal_eval(last)
    assert eval(head + "true" + tail) == f"chrt -f {consts['CONTAINER_PRIORITY']}"
    assert eval(head + "false" + tail) == ""
