"""``simulate --bag``: write an offline closed-loop run as an MCAP bag with the ROS topic contract.

The offline run publishes what the ROS system would: per control tick the sensor streams
(``joint_states``, ``chamber1/pressure``, ``chamber2/pressure``), the ``reference``, the
``valve_command`` (stamped with the sensor sample it was computed from) and ``controller/state``,
so that one analysis serves both. Stamps and log times are simulated time offset by the wall-clock
start of the run; offline there is no transport latency, so a command's log time equals its stamp.
Topic names are absolute (``/joint_states``, ``/valve_command``, ...), as the live recorder
stores them for an axis in the root namespace. The run's configuration is stored as an MCAP
metadata record ``pneumatic_cascade``.
"""

from __future__ import annotations

import time

from ..core import topics
from ..core.config import AxisConfig
from ..core.controller import SIGNAL_NAMES
from . import BagWriter
from .cdr import (
    FluidPressure,
    JointState,
    JointTrajectory,
    JointTrajectoryPoint,
    encode_fluid_pressure,
    encode_joint_state,
    encode_joint_trajectory,
)

_NS = 1_000_000_000


def _absolute(topic: topics.Topic) -> str:
    """The topic's fully qualified name in the root namespace (what ``ros2 bag record`` stores)."""
    return "/" + topic.name.lstrip("/")


class OfflineBagWriter:
    """Collects one :func:`~pneumatic_cascade.core.simulation.simulate` run into a bag directory.

    Use ``simulate(cfg, on_tick=writer.on_tick)`` then :meth:`close`.
    """

    def __init__(self, path, cfg: AxisConfig, start_ns: int | None = None):
        self.cfg = cfg
        rec = cfg.recorder
        self.writer = BagWriter(
            path,
            chunk_size=rec.chunk_size_bytes,
            compression=rec.compression,
            bag_dir=not str(path).endswith(".mcap"),
            overwrite=True,
        )
        for t in topics.ALL_TOPICS:
            if t is not topics.DIAGNOSTICS:
                self.writer.add_topic(_absolute(t), t.msg_type, topics.offered_qos_yaml(t))
        self.writer.write_metadata({"source": "pneumatic-cascade simulate", **cfg.to_flat()})
        self.t0 = time.time_ns() if start_ns is None else start_ns
        self.A = cfg.cylinder.area_m2
        self.names = tuple(SIGNAL_NAMES)
        self.js, self.p1, self.p2, self.ref, self.cmd, self.state = (
            _absolute(t)
            for t in (
                topics.JOINT_STATES,
                topics.CHAMBER1_PRESSURE,
                topics.CHAMBER2_PRESSURE,
                topics.REFERENCE,
                topics.VALVE_COMMAND,
                topics.CONTROLLER_STATE,
            )
        )

    def on_tick(self, t, sample, ctrl, ref) -> None:
        """Write one control tick: the sample the controller used (``simulate``'s
        :class:`~pneumatic_cascade.core.simulation.Sample`: sensed values with
        ``simulation.sensor_model``), its reference and its output."""
        stamp = self.t0 + int(round(t * _NS))
        w = self.writer.write
        w(
            self.js,
            encode_joint_state(
                JointState(
                    stamp,
                    (topics.AXIS_JOINT,),
                    (sample.y,),
                    (sample.v,),
                    (self.A * (sample.p1 - sample.p2),),
                    "",
                )
            ),
            stamp,
        )
        w(self.p1, encode_fluid_pressure(FluidPressure(stamp, sample.p1, 0.0, "")), stamp)
        w(self.p2, encode_fluid_pressure(FluidPressure(stamp, sample.p2, 0.0, "")), stamp)
        yd, vd, ad, jd = ref
        w(
            self.ref,
            encode_joint_trajectory(
                JointTrajectory(
                    stamp,
                    (topics.AXIS_JOINT,),
                    (JointTrajectoryPoint((yd,), (vd,), (ad,), (jd,), int(round(t * _NS))),),
                    "",
                )
            ),
            stamp,
        )
        w(
            self.cmd,
            encode_joint_state(JointState(stamp, ("valve",), (ctrl.voltage,), (), (), "")),
            stamp,
        )
        w(
            self.state,
            encode_joint_state(JointState(stamp, self.names, ctrl.signals(), (), (), "")),
            stamp,
        )

    def close(self) -> None:
        self.writer.close()
