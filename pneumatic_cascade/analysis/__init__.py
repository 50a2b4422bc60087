"""Bag analysis core (ROS-free): read a run's bag into columns, compute its figures, plot, report.

* :mod:`.reading` :func:`load_run` -> :class:`RunData` (streaming, bounded memory, topic remapping,
  rosbag2 zstd file/message compression, run config from the bag's metadata record)
* :mod:`.figures` :func:`compute_metrics`: tracking, pressure, valve/chattering, timing, metadata
* :mod:`.plots`   :func:`plot_runs`: paper Fig. 4/5, pressures, valve voltage, control periods (PNG)
* :mod:`.report`  :func:`format_table`, :func:`write_json`, :func:`write_report` (HTML / Markdown)
* :mod:`.faults`  :func:`find_faults`: following-error trips and safe-voltage spans (also ``up``'s)

A caller such as ``pneumatic_cascade.analysis.summary`` can use ``load_run`` + ``compute_metrics``
alone: neither imports matplotlib nor rclpy::

    from pneumatic_cascade.analysis import load_run, compute_metrics
    m = compute_metrics(load_run("runs/latest"))
    m["tracking"]["peak_error_m"], m["timing"]["missed_ticks"], m["run"]["read"]["complete"]
"""

from .figures import compute_metrics, error_series, steady_window, time_origin_ns
from .reading import (
    AnalysisError,
    RunData,
    Stream,
    find_config,
    load_run,
    opened_bag,
    parse_remaps,
    resolve_topics,
)

__all__ = [
    "AnalysisError",
    "RunData",
    "Stream",
    "compute_metrics",
    "error_series",
    "find_config",
    "load_run",
    "opened_bag",
    "parse_remaps",
    "resolve_topics",
    "steady_window",
    "time_origin_ns",
]
