"""Schema parameters of a node: :class:`SchemaParams` declares the
:func:`~pneumatic_cascade.core.config.schema` keys of the sections a node uses (the schema default,
a ParameterDescriptor with doc, unit, range and rule), builds the node's AxisConfig from them and
keeps it current. A change is validated by the schema (coercion and the cross-key rules) and
rejected with the ConfigError text as ``SetParametersResult.reason``; an accepted one goes to the
node's ``apply`` callback. ROS-level types are dynamic and checked by the schema instead, so an
integer gain is stored as a float and a string gets the schema's message."""

from __future__ import annotations

from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple

from ..core.config import SECTIONS, AxisConfig, ConfigError, coerce, schema

_SCHEMA = schema()


def schema_keys(sections: Iterable[str], extra_keys: Iterable[str] = ()) -> List[str]:
    """The schema keys of ``sections`` (in schema order) plus ``extra_keys``."""
    sections = tuple(sections)
    keys = [k for k in _SCHEMA if k.split(".", 1)[0] in sections]
    for k in extra_keys:
        if k not in _SCHEMA:
            raise KeyError(f"{k!r} is not a schema key")
        if k not in keys:
            keys.append(k)
    return keys


def _valid_text(meta: Dict[str, Any]) -> str:
    """The valid values of a schema field: its interval with the unit, or its choices."""
    choices = meta.get("choices") or ()
    if choices:
        return "one of " + ", ".join(map(str, choices))
    bounds = meta.get("bounds")
    if bounds is not None:
        unit = meta.get("unit", "-")
        return bounds.text + ("" if unit == "-" else " " + unit)
    return {"node_name": "a ROS node name, relative or absolute"}.get(meta.get("check"), "")


def _rule_text(meta: Dict[str, Any]) -> str:
    """The valid values and why they end there, as ``ros2 param describe`` shows them."""
    valid, bounds = _valid_text(meta), meta.get("bounds")
    return f"{valid}: {bounds.why}" if bounds is not None else valid


def descriptor(key: str):
    """The ParameterDescriptor of schema key ``key``: doc, unit, default and the valid values in
    the description; the rule with its reason as ``additional_constraints``; a closed interval also
    as ``floating_point_range`` / ``integer_range`` (an open bound such as ``> 0`` has no range
    form, and a closed range would admit the bound itself)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    f = _SCHEMA[key]
    meta = f.metadata
    unit = meta.get("unit", "-")
    valid = _valid_text(meta)
    ranges = {}
    bounds = meta.get("bounds")
    if bounds is not None and bounds.closed:
        if type(f.default) is float:
            ranges["floating_point_range"] = [
                FloatingPointRange(from_value=float(bounds.lo), to_value=float(bounds.hi), step=0.0)
            ]
        elif type(f.default) is int:
            ranges["integer_range"] = [
                IntegerRange(from_value=int(bounds.lo), to_value=int(bounds.hi), step=0)
            ]
    return ParameterDescriptor(
        description=f"{meta.get('doc', '')} [{unit}] (default {f.default!r})"
        + (f"; valid: {valid}" if valid else ""),
        additional_constraints=_rule_text(meta),
        dynamic_typing=True,
        **ranges,
    )


def parameter_overrides(node) -> Dict[str, Any]:
    """``{name: value}`` of the node's parameter overrides (params files, ``-p``)."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    return {name: p.value for name, p in overrides.items()}


def check_unknown_overrides(node, sections: Iterable[str]) -> None:
    """Refuse an override of a key that looks like a schema key but is not one (a typo)."""
    sections = set(sections) | set(SECTIONS)
    for name in parameter_overrides(node):
        sec = name.split(".", 1)[0]
        if sec in sections and name not in _SCHEMA:
            raise ConfigError(f"unknown config key '{name}'")


class SchemaParams:
    """The schema parameters of one node and the AxisConfig built from them.

    ``validate(new_cfg, changed_keys)`` may raise ConfigError / ValueError to reject a change (its
    text becomes the reason); whatever it returns is passed on as ``prepared`` to
    ``apply(old_cfg, new_cfg, changed_keys, prepared)``, which runs after rclpy stored the values.
    Non-schema parameters (``use_sim_time``, node-only ones) are left alone.
    """

    def __init__(
        self,
        node,
        sections: Sequence[str],
        extra_keys: Sequence[str] = (),
        validate: Optional[Callable] = None,
        apply: Optional[Callable] = None,
    ):
        self.node = node
        self.keys = schema_keys(sections, extra_keys)
        self.keyset = frozenset(self.keys)
        self._validate = validate
        self._apply = apply
        self._pending: Optional[Tuple[AxisConfig, frozenset, Any]] = None
        self._refused: Optional[Tuple[Any, str]] = None  # (swapped Parameter, reason): _pre_set
        check_unknown_overrides(node, sections)
        overrides = parameter_overrides(node)
        values = {}
        for key in self.keys:
            raw = overrides[key] if key in overrides else _SCHEMA[key].default
            values[key] = coerce(key, raw)  # ConfigError names key and value
        self.cfg = AxisConfig().replace(**values)  # + cross checks
        for key in self.keys:
            node.declare_parameter(key, values[key], descriptor(key), ignore_override=True)
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def value(self, key: str) -> Any:
        sec, name = key.split(".", 1)
        return getattr(getattr(self.cfg, sec), name)

    # rclpy callbacks ---------------------------------------------------------------------
    def _pre_set(self, params):
        """Integers for float keys become floats (``ros2 param set ... 2000`` is an integer), and
        integral floats for integer keys integers. A value the schema refuses is swapped for the
        value in force: rclpy checks a descriptor's range *before* the on-set callbacks and would
        refuse with its own "out of range" text; swapped, the set reaches :meth:`_on_set`, which
        refuses it with the schema's reason (key, value, bound and why)."""
        from rclpy.parameter import Parameter

        self._refused = None
        out = []
        for p in params:
            if p.name in self.keyset:
                kind, value = type(_SCHEMA[p.name].default), p.value
                if kind is float and isinstance(value, int) and not isinstance(value, bool):
                    p = Parameter(p.name, Parameter.Type.DOUBLE, float(value))
                elif (
                    kind is int
                    and isinstance(value, float)
                    and value.is_integer()
                    and abs(value) < 2.0**63
                ):
                    p = Parameter(p.name, Parameter.Type.INTEGER, int(value))
                try:
                    coerce(p.name, p.value)
                except ConfigError as exc:
                    cur = self.node.get_parameter(p.name)
                    p = Parameter(p.name, cur.type_, cur.value)  # a fresh object, see _on_set
                    if self._refused is None:
                        self._refused = (p, str(exc))
            out.append(p)
        return out

    def _on_set(self, params):
        from rcl_interfaces.msg import SetParametersResult

        refused, self._refused = self._refused, None
        self._pending = None
        if refused is not None and any(p is refused[0] for p in params):
            return SetParametersResult(successful=False, reason=refused[1])
        changes = {p.name: p.value for p in params if p.name in self.keyset}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            for key, value in changes.items():
                coerce(key, value)
            new_cfg = self.cfg.replace(**changes)
            keys = frozenset(changes)
            prepared = self._validate(new_cfg, keys) if self._validate else None
        except (ConfigError, ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = (new_cfg, keys, prepared)
        return SetParametersResult(successful=True)

    def _post_set(self, params):
        if self._pending is None:
            return
        new_cfg, keys, prepared = self._pending
        self._pending = None
        old, self.cfg = self.cfg, new_cfg
        if self._apply is not None:
            self._apply(old, new_cfg, keys, prepared)


def declare_node_param(
    node, name: str, default: Any, doc: str, read_only: bool = False, choices: Sequence[Any] = ()
) -> Any:
    """Declare a node-only (non-schema) parameter; return its value (choices checked)."""
    from rcl_interfaces.msg import ParameterDescriptor

    d = ParameterDescriptor(
        description=doc,
        read_only=read_only,
        additional_constraints=("one of " + ", ".join(map(str, choices))) if choices else "",
    )
    value = node.declare_parameter(name, default, d).value
    if choices and value not in choices:
        raise ConfigError(
            f"parameter '{name}' = {value!r}: must be one of {', '.join(map(str, choices))}"
        )
    return value
