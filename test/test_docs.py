"""The docs and the command-line help against the code (ROS-free, no node started).

* every repository path cited in README.md and docs/**/*.md exists (module paths, config files,
  docs, scripts, Markdown links and their #anchors);
* the topic tables of README.md and docs/topics.md equal :mod:`pneumatic_cascade.core.topics`;
* every ``pneumatic-cascade ...`` command in README.md and docs/*.md parses, and every
  subcommand's ``--help`` prints, without "(default: None)";
* ``up --help`` names the default layout (one process) and the valve driver;
* README.md stays a short guide (at most 10 000 bytes) and names the make targets CI runs;
* the launch arguments documented (docs/running.md, the launch files' docstrings) are the ones
  the launch files declare;
* the valve driver's live parameters in docs/hardware.md are the ones the node applies live.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import io
import re
import shlex
import unicodedata
from pathlib import Path

import pytest

from pneumatic_cascade.cli import build_parser
from pneumatic_cascade.core import topics

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = [README, *sorted((REPO / "docs").rglob("*.md"))]
#: The guides whose commands must parse (the decision records and the measurements quote
#: commands as they were run).
GUIDES = [README, *sorted((REPO / "docs").glob("*.md"))]
README_MAX_BYTES = 10_000

#: Files the docs cite that a command writes, not the repository: path -> (subcommand, option)
#: whose default it is (checked below).
GENERATED = {"config/identified.yaml": ("identify", "--out")}

#: A repository path in running text: config/..., docs/..., pneumatic_cascade/..., scripts/...
PATH_RE = re.compile(
    r"(?<![\w/.-])((?:pneumatic_cascade|config|docs|scripts|launch|test|\.ci)/[\w./-]*\w)"
)
#: A module cited by its package: core/handoff, nodes/axis_container.py, hardware/iomap.py
PACKAGES = ("core", "hardware", "ident", "bag", "analysis", "nodes", "runtime", "cli", "bench")
MODULE_RE = re.compile(r"(?<![\w/.-])((?:%s)/\w+)" % "|".join(PACKAGES))
LINK_RE = re.compile(r"\]\(([^)\s]+)\)")
FENCE_RE = re.compile(r"^[ \t]*```[^\n]*\n(.*?)^[ \t]*```", re.S | re.M)
INLINE_RE = re.compile(r"`([^`]+)`")


def _rel(path: Path) -> str:
    return path.relative_to(REPO).as_posix()


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = unicodedata.normalize("NFC", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set:
    text = FENCE_RE.sub("", path.read_text())
    return {_slug(m.group(1)) for m in re.finditer(r"^#+\s+(.+?)\s*$", text, re.M)}


def _subparsers(parser: argparse.ArgumentParser) -> dict:
    """``{name: parser}`` of the direct subcommands of ``parser`` (aliases included)."""
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            out.update(action.choices)
    return out


def _all_parsers():
    """``(command words, parser)`` of the tool and of every subcommand, nested ones too."""
    todo = [((), build_parser())]
    while todo:
        words, parser = todo.pop(0)
        yield words, parser
        for name, sub in _subparsers(parser).items():
            todo.append((words + (name,), sub))


def _help(parser: argparse.ArgumentParser) -> str:
    return " ".join(parser.format_help().split())


def _parse(argv):
    """Parse ``argv`` with the tool's parser: ``None`` if it parses (or prints its help), else
    the error argparse printed."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            build_parser().parse_args(argv)
        except SystemExit as exc:
            if exc.code != 0:
                return err.getvalue().strip() or f"exit {exc.code}"
    return None


def _commands(path: Path):
    """The ``pneumatic-cascade`` command lines in the fenced code of ``path`` (continuation
    lines joined, comments dropped), as argv lists without the program."""
    for block in FENCE_RE.findall(path.read_text()):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.strip()
            if line.split(" ", 1)[0].endswith("pneumatic-cascade"):
                yield line, shlex.split(line, comments=True)[1:]


def _mentions(path: Path):
    """The code spans in the running text of ``path`` that name a subcommand (`up --hardware
    modbus`, `pneumatic-cascade identify --out`), as words without the program (a span names a
    command and options, not always a whole command)."""
    commands = set(_subparsers(build_parser()))
    for span in INLINE_RE.findall(FENCE_RE.sub("", path.read_text())):
        words = span.split()
        program = bool(words) and words[0].endswith("pneumatic-cascade")
        if program:
            words = words[1:]
        if words and words[0] in commands and (program or len(words) > 1):
            yield " ".join(span.split()), words


def _table(path: Path, header: str):
    """The rows (cells stripped of backticks) of the Markdown table of ``path`` whose header
    row starts with ``header``."""
    rows, inside = [], False
    for line in path.read_text().splitlines():
        if line.startswith(header):
            inside = True
            continue
        if inside:
            if not line.startswith("|"):
                break
            cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
            if not set("".join(cells)) <= set("-: "):
                rows.append(cells)
    assert rows, f"{_rel(path)}: no table with header {header!r}"
    return rows


# ------------------------------------------------------------------ size and cited paths
def test_readme_is_a_short_guide():
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, (
        f"README.md is {size} bytes (at most {README_MAX_BYTES}): move the detail into docs/"
    )


@pytest.mark.parametrize("doc", DOCS, ids=_rel)
def test_cited_repository_paths_exist(doc):
    text = doc.read_text()
    missing = []
    for cited in sorted(set(PATH_RE.findall(text))):
        if cited not in GENERATED and not (REPO / cited).exists():
            missing.append(cited)
    for cited in sorted(set(MODULE_RE.findall(text))):
        base = REPO / "pneumatic_cascade" / cited
        if not (base.with_suffix(".py").exists() or base.is_dir()):
            missing.append(cited)
    assert not missing, f"{_rel(doc)} cites paths that do not exist: {missing}"


@pytest.mark.parametrize("doc", DOCS, ids=_rel)
def test_links_resolve(doc):
    broken = []
    for target in LINK_RE.findall(FENCE_RE.sub("", doc.read_text())):
        if re.match(r"[a-z]+:", target):
            continue  # a URL
        file_part, _, anchor = target.partition("#")
        dest = (doc.parent / file_part).resolve() if file_part else doc
        if not dest.exists():
            broken.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(f"{target} (no such heading)")
    assert not broken, f"{_rel(doc)}: broken links {broken}"


@pytest.mark.parametrize("doc", DOCS, ids=_rel)
def test_code_spans_are_closed(doc):
    """Fences and backticks pair up (else the span scans above would read the wrong text)."""
    text = FENCE_RE.sub("", doc.read_text())
    assert "```" not in text, f"{_rel(doc)}: a code fence is not closed"
    assert text.count("`") % 2 == 0, f"{_rel(doc)}: an odd number of backticks"


def test_generated_paths_are_command_defaults():
    """GENERATED paths are what a command writes by default."""
    parsers = dict(_all_parsers())
    for path, (command, option) in GENERATED.items():
        action = next(a for a in parsers[(command,)]._actions if option in a.option_strings)
        assert str(action.default) == path, (path, command, option, action.default)
        assert not (REPO / path).exists() or path in GENERATED


# ------------------------------------------------------------------ topic contract
def _contract_rows():
    return [
        [t.name, t.msg_type, f"{'reliable' if t.reliable else 'best effort'}, keep last {t.depth}"]
        for t in topics.ALL_TOPICS
    ]


@pytest.mark.parametrize("doc", ["README.md", "docs/topics.md"])
def test_topic_table_matches_core_topics(doc):
    rows = [row[:3] for row in _table(REPO / doc, "| topic | type | QoS")]
    assert rows == _contract_rows(), f"{doc}: the topic table differs from core/topics.py"


# ------------------------------------------------------------------ command line
COMMANDS = [words for words, _parser in _all_parsers()]


@pytest.mark.parametrize("words", COMMANDS, ids=[" ".join(w) or "-" for w in COMMANDS])
def test_help_prints_without_default_none(words):
    assert _parse([*words, "--help"]) is None
    text = _help(dict(_all_parsers())[words])
    assert "(default: None)" not in text, f"pneumatic-cascade {' '.join(words)} --help"


def test_up_help_names_the_default_layout():
    parsers = dict(_all_parsers())
    up = _help(parsers[("up",)])
    assert "by default in one process" in up
    assert "--no-composed: one process per node" in up
    assert "separate processes" not in up
    assert "valve_driver with --hardware modbus" in up
    line = re.search(r"\bup\s+(.*?)\s+demo\b", _help(parsers[()])).group(1)
    assert "by default in one process" in line and "separate processes" not in line


def test_config_help_says_replace_or_append():
    parsers = dict(_all_parsers())

    def config_help(command):
        action = next(a for a in parsers[(command,)]._actions if "--config" in a.option_strings)
        return " ".join(action.help.split())

    for command in ("up", "simulate", "sweep", "emulate", "calibrate"):
        assert "replace the default files" in config_help(command), command
    assert "appended" in config_help("experiment")


def test_experiment_ros_options_have_help():
    parsers = dict(_all_parsers())
    for action in parsers[("experiment",)]._actions:
        assert action.help, f"experiment {action.option_strings}: no help"


GUIDE_COMMANDS = [(doc, line, argv) for doc in GUIDES for line, argv in _commands(doc)]


def test_guides_name_commands():
    named = {argv[0] for doc, _line, argv in GUIDE_COMMANDS if doc == README}
    assert {"up", "simulate", "experiment", "identify", "analyze", "replay"} <= named


@pytest.mark.parametrize(
    "doc,line,argv", GUIDE_COMMANDS, ids=[f"{_rel(d)}: {c}" for d, c, _ in GUIDE_COMMANDS]
)
def test_documented_commands_parse(doc, line, argv):
    error = _parse(argv)
    assert error is None, f"{_rel(doc)}: `{line}` does not parse: {error}"


MENTIONS = [(doc, span, words) for doc in GUIDES for span, words in _mentions(doc)]


@pytest.mark.parametrize(
    "doc,span,words", MENTIONS, ids=[f"{_rel(d)}: {c}" for d, c, _ in MENTIONS]
)
def test_documented_options_exist(doc, span, words):
    """A code span such as `pneumatic-cascade identify --out` names a subcommand and options
    that exist."""
    parser, rest = build_parser(), list(words)
    while rest and rest[0] in _subparsers(parser):
        parser = _subparsers(parser)[rest.pop(0)]
    assert len(rest) < len(words), f"{_rel(doc)}: `{span}`: no subcommand"
    options = {o for a in parser._actions for o in a.option_strings}
    unknown = [w for w in rest if w.startswith("-") and w.split("=", 1)[0] not in options]
    assert not unknown, f"{_rel(doc)}: `{span}`: unknown options {unknown}"


def test_make_targets():
    """README's make targets exist; the ones CI runs (.ci/run) are in the README."""
    makefile = (REPO / "Makefile").read_text()
    targets = set(re.findall(r"^([\w-]+):", makefile, re.M))
    named = set(re.findall(r"\bmake ([\w-]+)", README.read_text()))
    assert named <= targets, named - targets
    ci = set(re.findall(r"^\s*make ([\w-]+)", (REPO / ".ci/run").read_text(), re.M))
    assert ci and ci <= named, ci - named
    assert "make test" in FENCE_RE.findall(README.read_text())[0]


# ------------------------------------------------------------------ launch arguments
LAUNCH_FILES = sorted((REPO / "launch").glob("*.launch.py"))


def _declared_arguments(path: Path) -> set:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if (
            isinstance(node, ast.Call)
            and getattr(node.func, "id", getattr(node.func, "attr", None))
            == "DeclareLaunchArgument"
        ):
            names.add(node.args[0].value)
    return names


def _docstring_arguments(path: Path) -> set:
    doc = ast.get_docstring(ast.parse(path.read_text()))
    block = doc.split("Arguments:", 1)[1].split("\n\n", 1)[0]
    return set(re.findall(r"^    (\w+)\s{2,}", block, re.M))


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_arguments_documented(path):
    declared = _declared_arguments(path)
    documented = {row[0] for row in _table(REPO / "docs/running.md", "| argument | default")}
    assert declared and documented == declared, documented ^ declared
    assert _docstring_arguments(path) == declared, _docstring_arguments(path) ^ declared


# ------------------------------------------------------------------ valve driver parameters
def _constant_strings(module: Path, name: str) -> set:
    for node in ast.walk(ast.parse(module.read_text())):
        if isinstance(node, ast.Assign) and any(
            getattr(t, "id", None) == name for t in node.targets
        ):
            return {
                c.value
                for c in ast.walk(node.value)
                if isinstance(c, ast.Constant) and isinstance(c.value, str)
            }
    raise AssertionError(f"{_rel(module)} defines no {name}: point this test at the live keys")


def _documented_keys(text: str, label: str) -> set:
    """The keys of the paragraph that starts with ``label``: ``driver.x``, then ``y`` short for
    ``driver.y``."""
    para = text.split(label, 1)[1].split("\n\n", 1)[0]
    keys, section = set(), None
    for item in re.findall(r"`([\w.*]+)`", para):
        if "." in item:
            section = item.split(".", 1)[0]
            keys.add(item)
        elif section == "driver":
            keys.add(f"driver.{item}")
    return keys


def test_valve_driver_live_keys_documented():
    node = REPO / "pneumatic_cascade/nodes/valve_driver.py"
    driver = {f"driver.{k}" for k in _constant_strings(node, "_LIVE_DRIVER_KEYS") - {"driver."}}
    simulator = _constant_strings(node, "_LIVE_SIMULATOR_KEYS")
    text = (REPO / "docs/hardware.md").read_text()
    live = _documented_keys(text, "**Live parameters**")
    configure = _documented_keys(text, "**Parameters taken at configure**")
    documented = {k for k in live if k.startswith(("driver.", "simulator."))}
    assert documented == driver | simulator, documented ^ (driver | simulator)
    assert not live & configure, live & configure
