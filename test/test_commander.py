"""Who may command the valve (pneumatic_cascade.core.commander), without rclpy: the gate's states
from the graph's writers and the reader's matched count, the per-message sequence detector, the
latch and its reset by a handover, and the schema rule of ``simulator.commander_node``."""

import pytest

from pneumatic_cascade.core.commander import (
    ACCEPTING,
    FAULT,
    IDENTIFYING,
    NO_WRITER,
    UNKNOWN_NAMESPACE,
    UNKNOWN_NODE_NAME,
    CommandGate,
    applies_commands_of,
    resolve_node_name,
    writer_name,
)
from pneumatic_cascade.core.config import AxisConfig, ConfigError, load_config

CTRL = ("cascade_controller", "/")
FOREIGN = ("rogue_pub", "/tools")
UNNAMED = (UNKNOWN_NODE_NAME, UNKNOWN_NAMESPACE)


def accepting_gate():
    g = CommandGate("/cascade_controller")
    assert g.assess([CTRL], 1, 0.0, g.breaks) == (
        ACCEPTING,
        "valve_command from the commander /cascade_controller accepted",
    )
    assert g.open and g.state == ACCEPTING
    return g


def feed(g, seqs):
    return [g.admit(s) for s in seqs]


def test_names_resolve_in_the_namespace():
    assert resolve_node_name("cascade_controller", "/") == "/cascade_controller"
    assert resolve_node_name("cascade_controller", "/axis2") == "/axis2/cascade_controller"
    assert resolve_node_name("sub/ctrl", "/axis2/") == "/axis2/sub/ctrl"
    assert resolve_node_name("/other/ctrl", "/axis2") == "/other/ctrl"
    assert writer_name("rogue_pub", "/tools") == "/tools/rogue_pub"
    assert writer_name(*UNNAMED) is None and writer_name("", "/") is None


def test_closed_until_the_graph_names_the_commander():
    g = CommandGate("/cascade_controller")
    assert not g.open and g.state == NO_WRITER
    assert feed(g, [1, 2]) == [False, False]  # before any check: not applied
    # matched but not in the graph yet / named unknown: not the commander
    assert g.assess([], 1, 0.0, g.breaks) is None and g.state == IDENTIFYING and g.recheck
    assert g.assess([UNNAMED], 1, 0.1, g.breaks) is None and not g.open
    assert g.assess([CTRL], 1, 0.2, g.breaks)[0] == ACCEPTING
    assert feed(g, [3, 4, 5]) == [True, True, True]  # continues the tracked sequence
    assert g.refused == 2


def test_interleaved_second_writer_is_refused_at_the_first_message():
    g = accepting_gate()
    assert feed(g, [100, 101]) == [True, True]
    # a foreign writer's message before its match reached the graph check: jump back or ahead
    assert g.admit(7) is False and not g.open and g.state == IDENTIFYING and g.recheck
    assert g.admit(102) is False  # the commander's next: also refused
    g2 = accepting_gate()
    feed(g2, [100])
    assert g2.admit(5000) is False and g2.breaks == 1  # ahead of the commander


def test_foreign_writer_latches_until_named_commander_again():
    g = accepting_gate()
    feed(g, [1, 2])
    ev = g.assess([CTRL, FOREIGN], 2, 1.0, g.breaks)
    assert ev[0] == FAULT and "/tools/rogue_pub" in ev[1] and "/cascade_controller" in ev[1]
    assert not g.open and g.latched and g.foreign == ("/tools/rogue_pub",)
    assert g.assess([CTRL, FOREIGN], 2, 2.0, g.breaks) is None  # logged once
    # the foreign writer leaves: still latched (no restart by itself), the text says so
    assert g.assess([CTRL], 1, 3.0, g.breaks) is None
    assert g.state == FAULT and not g.open and g.foreign == ()
    assert "/tools/rogue_pub" in g.message() and "gone" in g.message()
    assert feed(g, [3, 4]) == [False, False]
    # reset = naming the commander again; applied once the graph confirms it
    assert g.refusal("/cascade_controller", [CTRL], 1) is None
    g.hand_over("/cascade_controller")
    assert not g.open and g.state == IDENTIFYING
    assert g.assess([CTRL], 1, 4.0, g.breaks)[0] == ACCEPTING
    assert g.admit(5) and g.admit(6)


def test_handover_refused_while_another_node_writes():
    g = accepting_gate()
    why = g.refusal("/tester", [CTRL, ("tester", "/")], 2)
    assert "/cascade_controller" in why and "stop it first" in why
    assert "not name" in g.refusal("/tester", [("tester", "/")], 2)  # one matched, unlisted
    assert g.refusal("/tester", [("tester", "/")], 1) is None
    assert g.open  # a refusal changes nothing


def test_handover_to_a_new_node():
    g = accepting_gate()
    feed(g, [500, 501])
    g.hand_over("/tester")  # the old commander has stopped
    assert feed(g, [38, 39]) == [False, False]  # shut until confirmed
    assert g.breaks == 0  # its own numbering: no break
    assert g.assess([("tester", "/")], 1, 0.0, g.breaks)[0] == ACCEPTING
    assert feed(g, [40, 41]) == [True, True]
    assert g.assess([("tester", "/"), CTRL], 2, 1.0, g.breaks)[0] == FAULT
    assert "/cascade_controller" in g.fault_text  # the old commander is foreign now


def test_commander_restart_is_not_a_fault():
    g = accepting_gate()
    feed(g, [900, 901])
    assert g.admit(1) is False and g.state == IDENTIFYING  # new writer numbers from 1
    # graph: the stale entry and the new one, both the commander's
    assert g.assess([CTRL, CTRL], 2, 0.5, g.breaks)[0] == ACCEPTING
    assert feed(g, [2, 3]) == [True, True]
    assert not g.latched


def test_break_during_the_graph_query_keeps_the_gate_shut():
    g = accepting_gate()
    feed(g, [10])
    breaks = g.breaks
    g.admit(3)  # between the graph read and assess
    assert g.assess([CTRL], 1, 0.0, breaks) is None and not g.open and g.recheck
    assert g.assess([CTRL], 1, 0.1, g.breaks)[0] == ACCEPTING


def test_unnamed_writer_becomes_a_fault_after_the_timeout():
    g = CommandGate("/cascade_controller", identify_timeout_s=2.0)
    g.assess([CTRL], 1, 0.0, g.breaks)
    assert g.assess([CTRL, UNNAMED], 2, 10.0, g.breaks) is None and g.state == IDENTIFYING
    assert g.assess([CTRL, UNNAMED], 2, 11.9, g.breaks) is None and g.state == IDENTIFYING
    ev = g.assess([CTRL, UNNAMED], 2, 12.0, g.breaks)
    assert ev[0] == FAULT and "does not name" in ev[1] and g.latched
    # a matched writer missing from the graph counts as unnamed too
    h = CommandGate("/cascade_controller", identify_timeout_s=2.0)
    h.assess([CTRL], 2, 0.0, h.breaks)
    assert h.state == IDENTIFYING and h.unidentified == 1


def test_commander_leaving_is_no_fault_and_listed_but_unmatched_is_not_accepted():
    g = accepting_gate()
    assert g.assess([], 0, 1.0, g.breaks) is None and g.state == NO_WRITER and not g.open
    assert g.assess([CTRL], 0, 2.0, g.breaks) is None and g.state == NO_WRITER  # not matched
    assert g.assess([CTRL], 1, 3.0, g.breaks)[0] == ACCEPTING and not g.latched


def test_no_sequence_numbers_leaves_the_graph_to_decide():
    g = CommandGate("/cascade_controller")
    assert g.admit(None) is False
    g.assess([CTRL], 1, 0.0, g.breaks)
    assert g.admit(None) is True


def test_schema_field_and_rule():
    assert AxisConfig().simulator.commander_node == "cascade_controller"
    for ok in ("cascade_controller", "/axis2/cascade_controller", "sub/node_2", "_x"):
        assert load_config((), {"simulator.commander_node": ok}).simulator.commander_node == ok
    for bad in ("", "2ctrl", "a b", "/axis2/", "a//b", "~/x", "ctrl-1"):
        with pytest.raises(ConfigError) as err:
            load_config((), {"simulator.commander_node": bad})
        assert "simulator.commander_node" in str(err.value) and repr(bad) in str(err.value)
    with pytest.raises(ConfigError, match="must be a string"):
        load_config((), {"simulator.commander_node": 3})


def test_applies_commands_of_reads_the_plant_status_the_trajectory_waits_for():
    ok = {"commander": "/cascade_controller", "command_source": ACCEPTING, "watchdog": "ok"}
    assert applies_commands_of(ok, ["/cascade_controller"]) is True
    assert applies_commands_of(ok, ["/other", "/cascade_controller"]) is True
    assert applies_commands_of(ok, ["/ns/cascade_controller"]) is False  # another node
    assert applies_commands_of(ok, []) is False
    assert applies_commands_of({**ok, "watchdog": "waiting"}, ["/cascade_controller"]) is False
    assert applies_commands_of({**ok, "watchdog": "tripped"}, ["/cascade_controller"]) is False
    for state in (NO_WRITER, IDENTIFYING, FAULT):
        assert (
            applies_commands_of({**ok, "command_source": state}, ["/cascade_controller"]) is False
        )
    # an output stage (the valve driver's) applies commands only while enabled
    assert applies_commands_of({**ok, "output": "enabled"}, ["/cascade_controller"]) is True
    for state in ("disabled", "fault"):
        assert applies_commands_of({**ok, "output": state}, ["/cascade_controller"]) is False
    # a plant of another package (no command items): nothing to judge
    assert applies_commands_of({"y_m": "0.5"}, ["/cascade_controller"]) is None
