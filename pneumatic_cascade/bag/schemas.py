"""ros2msg schema texts (MCAP Schema data) exactly as rosbag2's MCAP storage plugin writes them.

For a type, rosbag2 (``MessageDefinitionCache::get_full_text``) stores the raw text of its ``.msg``
file, then each dependency once, depth first, in sorted order of the names as written, each after
``"\n" + "=" * 80 + "\n" + "MSG: " + name + "\n"``.

Texts come from ``<prefix>/share/<pkg>/msg/<Type>.msg`` for each prefix of ``AMENT_PREFIX_PATH``,
then ``sys.prefix``; without one, from the copies in :mod:`._embedded_msgs` (``python -m
pneumatic_cascade.bag.schemas --generate``), so the bag code works ROS-free. ``rosbags``'
``generate_msgdef`` cannot replace them: it drops the comments and blank lines rosbag2 writes.
RIHS01 type hashes (``topic_type_hash``) are computed by ``rosbags`` (``hash_rihs01``) from the
very text written, so hash and schema always agree.
"""

from __future__ import annotations

import os
import re
import sys
from functools import lru_cache
from pathlib import Path
from typing import Dict, Iterable, List, Optional

from ..core import topics
from . import _embedded_msgs

__all__ = [
    "SEPARATOR",
    "CONTRACT_TYPES",
    "normalize_type",
    "ament_prefixes",
    "find_interface_file",
    "msg_text",
    "message_definition",
    "type_hash",
    "dependencies",
    "generate_embedded_module",
]

SEPARATOR = "=" * 80

#: The message types of the topic contract (``pkg/msg/Type``), in contract order, each once.
CONTRACT_TYPES = tuple(dict.fromkeys(t.msg_type for t in topics.ALL_TOPICS))

# The regular expressions of rosbag2_storage_mcap/src/message_definition_cache.cpp.
_PACKAGE_TYPENAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    (
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
    )
)


class SchemaError(LookupError):
    """No message definition for a type (no .msg file in any prefix and no embedded copy)."""


def normalize_type(name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``."""
    m = _PACKAGE_TYPENAME.match(name)
    if not m:
        raise SchemaError("message type name %r is not of the form pkg/msg/Type" % name)
    return "%s/%s%s" % (m.group(1), m.group(2) or "msg/", m.group(3))


def ament_prefixes() -> List[str]:
    """Install prefixes searched for ``share/<pkg>/msg`` files, in order, without duplicates."""
    out: List[str] = []
    for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if p and p not in out:
            out.append(p)
    return out


def find_interface_file(msg_type: str, suffix: str = ".msg") -> Optional[Path]:
    """``<prefix>/share/<pkg>/msg/<Type><suffix>`` in the first prefix that has it, or None."""
    pkg, ns, name = normalize_type(msg_type).split("/")
    for prefix in ament_prefixes():
        path = Path(prefix, "share", pkg, ns, name + suffix)
        if path.is_file():
            return path
    return None


@lru_cache(maxsize=None)
def msg_text(msg_type: str) -> str:
    """Raw text of the ``.msg`` file of ``msg_type`` (installed file, else the embedded copy)."""
    full = normalize_type(msg_type)
    path = find_interface_file(full)
    if path is not None:
        with open(path, "r", encoding="utf-8", newline="") as f:
            return f.read()
    try:
        return _embedded_msgs.MSG_TEXTS[full]
    except KeyError:
        raise SchemaError(
            "no .msg file for %s in %s and no embedded copy" % (full, ", ".join(ament_prefixes()))
        ) from None


def dependencies(text: str, package: str) -> List[str]:
    """Non-primitive field types of a .msg text, as rosbag2 finds them (sorted, names as written,
    a bare ``Type`` qualified with ``package``)."""
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        name = m.group(1)
        if name in _PRIMITIVES:
            continue
        deps.add(name if "/" in name else package + "/" + name)
    return sorted(deps)


@lru_cache(maxsize=None)
def message_definition(msg_type: str) -> str:
    """The full ros2msg schema text of ``msg_type`` as rosbag2 writes it into an MCAP Schema."""
    seen = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise SchemaError("recursion limit resolving the definition of %s" % msg_type)
        package = normalize_type(name).split("/")[0]
        text = msg_text(name)
        result = text
        for dep in dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                result += "\n" + SEPARATOR + "\nMSG: " + dep + "\n" + append(dep, depth - 1)
        return result

    return append(msg_type, 50)


def _dependency_closure(msg_types: Iterable[str]) -> List[str]:
    out: List[str] = []

    def visit(name: str) -> None:
        full = normalize_type(name)
        if full in out:
            return
        out.append(full)
        for dep in dependencies(msg_text(full), full.split("/")[0]):
            visit(dep)

    for t in msg_types:
        visit(t)
    return out


@lru_cache(maxsize=None)
def type_hash(msg_type: str) -> str:
    """RIHS01 type hash of ``msg_type``, computed by ``rosbags`` from :func:`message_definition`
    (the text written with it), '' if there is no definition or ``rosbags`` cannot parse it."""
    full = normalize_type(msg_type)
    try:
        text = message_definition(full)
    except SchemaError:
        return ""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    try:
        store.register(get_types_from_msg(text, full))
        return store.hash_rihs01(full)
    except Exception:  # noqa: BLE001 - rosbags' parser or hasher refused the text
        return ""


def _literal_pieces(line: str, width: int = 100 - 8) -> List[str]:
    """``line`` cut after spaces into pieces whose ``repr`` fits ``width`` (the line length)."""
    pieces: List[str] = []
    while len(repr(line)) > width:
        cuts = [i for i, c in enumerate(line) if c == " " and len(repr(line[: i + 1])) <= width]
        if not cuts:
            break
        pieces.append(line[: cuts[-1] + 1])
        line = line[cuts[-1] + 1 :]
    pieces.append(line)
    return pieces


def generate_embedded_module(
    path: Optional[str] = None, msg_types: Iterable[str] = CONTRACT_TYPES
) -> str:
    """Write (and return) the source of ``_embedded_msgs.py`` from the installed .msg files."""
    names = _dependency_closure(msg_types)
    texts: Dict[str, str] = {}
    for name in names:
        file = find_interface_file(name)
        if file is None:
            raise SchemaError("cannot generate: no .msg file for %s" % name)
        with open(file, "r", encoding="utf-8", newline="") as f:
            texts[name] = f.read()
    lines = [
        '"""Embedded copies of the contract\'s .msg files (ROS 2 Jazzy).',
        "",
        "GENERATED by ``python -m pneumatic_cascade.bag.schemas --generate`` from",
        "``<prefix>/share/<pkg>/msg/*.msg``; do not edit. Used only when no ROS install provides",
        "the files. Kept because rosbags' generated definitions drop the comments rosbag2 writes.",
        '"""',
        "",
        "MSG_TEXTS = {",
    ]
    for name in names:
        lines.append("    %r: (" % name)
        for line in texts[name].splitlines(keepends=True):
            lines.extend("        %r" % piece for piece in _literal_pieces(line))
        lines.append("    ),")
    lines.append("}")
    src = "\n".join(lines) + "\n"
    if path is not None:
        with open(path, "w", encoding="utf-8") as f:
            f.write(src)
    return src


def _main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--generate",
        action="store_true",
        help="regenerate pneumatic_cascade/bag/_embedded_msgs.py from the installed files",
    )
    parser.add_argument("types", nargs="*", help="print the schema text of these types")
    args = parser.parse_args(argv)
    if args.generate:
        target = Path(__file__).with_name("_embedded_msgs.py")
        generate_embedded_module(str(target))
        print("wrote", target)
    for t in args.types:
        print(message_definition(t))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
