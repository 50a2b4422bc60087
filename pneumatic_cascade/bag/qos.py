"""rosbag2 ``offered_qos_profiles`` in the Jazzy (metadata version 9) form.

rosbag2 Jazzy serializes the QoS policies by *name* (``rmw_qos_*_policy_to_str``: ``keep_last``,
``reliable``, ``volatile``, ``automatic``...) both in the MCAP channel metadata (a YAML string, as
``YAML::Dump`` of a sequence of maps) and in ``metadata.yaml`` (the same sequence, inline); only
metadata versions <= 8 used the integer enum values. When it reads version 9 it parses
reliability/durability/liveliness as names, so an integer there would be read as "unknown".

:func:`pneumatic_cascade.core.topics.offered_qos_yaml` (the contract) gives the integer form;
:func:`to_v9_yaml` turns that (or any rosbag2 QoS YAML) into the version 9 text with the same
values, which the bag writer stores. ``rosbags`` accepts both forms and compares them by value.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional

import yaml

from ..core import topics

__all__ = [
    "to_v9_profiles",
    "to_v9_yaml",
    "dump_profiles",
    "parse_profiles",
    "contract_qos_yaml",
    "find_contract_topic",
]

_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {
    0: "system_default",
    1: "reliable",
    2: "best_effort",
    3: "unknown",
    4: "best_available",
}
_DURABILITY = {
    0: "system_default",
    1: "transient_local",
    2: "volatile",
    3: "unknown",
    4: "best_available",
}
_LIVELINESS = {
    0: "system_default",
    1: "automatic",
    2: "manual_by_node",
    3: "manual_by_topic",
    4: "unknown",
    5: "best_available",
}
_ENUMS = {
    "history": _HISTORY,
    "reliability": _RELIABILITY,
    "durability": _DURABILITY,
    "liveliness": _LIVELINESS,
}
_TIMES = ("deadline", "lifespan", "liveliness_lease_duration")
_INFINITE = {"sec": 9223372036, "nsec": 854775807}
_ORDER = (
    "history",
    "depth",
    "reliability",
    "durability",
    "deadline",
    "lifespan",
    "liveliness",
    "liveliness_lease_duration",
    "avoid_ros_namespace_conventions",
)


def parse_profiles(text: Optional[str]) -> List[Dict[str, Any]]:
    """A QoS YAML string (either form) -> list of dicts (``[]`` for an empty string)."""
    if not text or not text.strip():
        return []
    data = yaml.safe_load(text)
    if data is None:
        return []
    if not isinstance(data, list) or not all(isinstance(x, dict) for x in data):
        raise ValueError("offered_qos_profiles is not a YAML sequence of maps: %r" % (text,))
    return data


def to_v9_profiles(profiles: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """Profiles with enum values as rosbag2 v9 names, keys in rosbag2 order, times as sec/nsec."""
    out = []
    for p in profiles:
        q: Dict[str, Any] = {}
        for key in _ORDER:
            value = p.get(key)
            if key in _ENUMS:
                if value is None:
                    value = "system_default"
                elif isinstance(value, int) and not isinstance(value, bool):
                    value = _ENUMS[key].get(value, "unknown")
                else:
                    value = str(value).lower()
            elif key in _TIMES:
                t = value if isinstance(value, dict) else _INFINITE
                value = {"sec": int(t.get("sec", 0)), "nsec": int(t.get("nsec", 0))}
            elif key == "depth":
                value = int(value or 0)
            else:
                value = bool(value)
            q[key] = value
        out.append(q)
    return out


def dump_profiles(profiles: List[Dict[str, Any]]) -> str:
    """Profiles -> YAML text laid out as yaml-cpp's ``YAML::Dump`` (no trailing newline)."""
    lines = []
    for p in profiles:
        first = True
        for key in _ORDER:
            value = p[key]
            lead = "- " if first else "  "
            first = False
            if isinstance(value, dict):
                lines.append("%s%s:" % (lead, key))
                lines.append("    sec: %d" % value["sec"])
                lines.append("    nsec: %d" % value["nsec"])
            elif isinstance(value, bool):
                lines.append("%s%s: %s" % (lead, key, "true" if value else "false"))
            else:
                lines.append("%s%s: %s" % (lead, key, value))
    return "\n".join(lines)


def to_v9_yaml(text: Optional[str]) -> str:
    """Any rosbag2 QoS YAML (integer or name form) -> the Jazzy v9 YAML string ('' stays '')."""
    return dump_profiles(to_v9_profiles(parse_profiles(text)))


def find_contract_topic(topic_name: str) -> Optional[topics.Topic]:
    """The contract topic a (possibly namespaced, e.g. ``/axis2/joint_states``) name refers to."""
    bare = topic_name.lstrip("/")
    best = None
    for t in topics.ALL_TOPICS:
        name = t.name.lstrip("/")
        if bare == name or bare.endswith("/" + name):
            if best is None or len(name) > len(best.name.lstrip("/")):
                best = t
    return best


def contract_qos_yaml(topic_name: str) -> Optional[str]:
    """v9 QoS YAML of the contract topic ``topic_name`` (via :func:`topics.offered_qos_yaml`)."""
    t = find_contract_topic(topic_name)
    return None if t is None else to_v9_yaml(topics.offered_qos_yaml(t))
