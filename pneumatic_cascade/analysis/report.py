"""Text table, JSON and a self-contained HTML / Markdown report of analysed runs."""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

__all__ = ["table_rows", "format_table", "write_json", "write_report", "read_status"]


def _f(x, scale=1.0, fmt="%.3f") -> str:
    if x is None:
        return "-"
    try:
        v = float(x) * scale
    except (TypeError, ValueError):
        return str(x)
    return "-" if math.isnan(v) else fmt % v


def read_status(m: Dict[str, Any]) -> str:
    """'complete' or e.g. 'TRUNCATED: 30000 of 50400 messages recovered (20400 lost)'."""
    r = m.get("run", {}).get("read", {})
    if not r or r.get("complete"):
        return "complete"
    lost, got = r.get("messages_lost"), r.get("messages_recovered", 0)
    s = "TRUNCATED" if r.get("truncated") else "DAMAGED"
    if r.get("bad_chunks"):
        s += " (%d bad chunks)" % r["bad_chunks"]
    if lost is not None:
        s += ": %d of %d messages recovered (%d lost)" % (got, r["messages_expected"], lost)
    else:
        s += ": %d messages recovered, loss after the cut unknown" % got
    if r.get("decode_errors"):
        s += ", %d undecodable" % r["decode_errors"]
    return s


def _src(text: Optional[str]) -> str:
    t = text or ""
    if t.startswith("controller/state"):
        return "controller/state"
    if "same stamp" in t:
        return "same-stamp reference"
    if "interpolated" in t:
        return "interpolated reference"
    if t.startswith("recomputed"):
        return "recomputed"
    return "none" if t.startswith("none") else t[:24]


def _trip_cell(f: Optional[Dict[str, Any]]) -> str:
    """'no', or 'yes, t = 1.234 s' (the reason and every span are in the notes and the JSON)."""
    if not f:
        return "-"
    if not f.get("tripped"):
        return "no" + (" (%d trip(s), reset)" % f["trips"] if f.get("trips") else "")
    return "yes, t = %s s" % _f(f["trip"]["t_s"])


def table_rows(records: Sequence[Dict[str, Any]]) -> List[List[str]]:
    """Rows ``[name, value per run...]`` of the summary table (the first row: the labels)."""

    def g(m, *path):
        for p in path:
            if not isinstance(m, dict):
                return None
            m = m.get(p)
        return m

    spec = [
        ("bag", lambda m: read_status(m)),
        ("mass [kg]", lambda m: _f(g(m, "run", "mass_kg"), fmt="%g")),
        ("controller", lambda m: str(g(m, "run", "controller") or "-")),
        ("control rate [Hz]", lambda m: _f(g(m, "timing", "control_rate_hz"), fmt="%.0f")),
        (
            "window [s]",
            lambda m: (
                "%s .. %s" % (_f(m["window_s"][0], fmt="%.2f"), _f(m["window_s"][1], fmt="%.2f"))
            ),
        ),
        ("peak |y-yd| window [mm]", lambda m: _f(g(m, "tracking", "peak_error_m"), 1e3)),
        ("RMS y-yd window [mm]", lambda m: _f(g(m, "tracking", "rms_error_m"), 1e3)),
        (
            "peak |y-yd| whole run [mm]",
            lambda m: _f(g(m, "tracking", "peak_error_whole_run_m"), 1e3),
        ),
        ("RMS y-yd whole run [mm]", lambda m: _f(g(m, "tracking", "rms_error_whole_run_m"), 1e3)),
        ("error from", lambda m: _src(g(m, "tracking", "error_source"))),
        (
            "peak |p~delta| window [kPa]",
            lambda m: _f(g(m, "pressure", "peak_pressure_error_pa"), 1e-3, "%.1f"),
        ),
        (
            "RMS p~delta window [kPa]",
            lambda m: _f(g(m, "pressure", "rms_pressure_error_pa"), 1e-3, "%.1f"),
        ),
        ("p~delta from", lambda m: _src(g(m, "pressure", "source"))),
        (
            "valve saturated window [%]",
            lambda m: _f(g(m, "valve", "saturated_fraction"), 100, "%.2f"),
        ),
        (
            "U total variation [V/s]",
            lambda m: _f(g(m, "valve", "total_variation_v_per_s"), fmt="%.1f"),
        ),
        (
            "U sign flips [% of ticks]",
            lambda m: _f(g(m, "valve", "sign_flip_fraction"), 100, "%.2f"),
        ),
        ("U RMS above cut-off [V]", lambda m: _f(g(m, "valve", "rms_above_cutoff_v"), fmt="%.4f")),
        (
            "U power above cut-off [%]",
            lambda m: _f(g(m, "valve", "power_fraction_above_cutoff"), 100, "%.2f"),
        ),
        ("commands", lambda m: _f(g(m, "timing", "commands"), fmt="%d")),
        ("missed ticks", lambda m: _f(g(m, "timing", "missed_ticks"), fmt="%d")),
        ("periods > 1.5 T", lambda m: _f(g(m, "timing", "late_periods"), fmt="%d")),
        (
            "period p50/p99/max [ms]",
            lambda m: "/".join(
                _f(g(m, "timing", "command_period_s", k), 1e3) for k in ("p50", "p99", "max")
            ),
        ),
        (
            "latency p50/p99/max [ms]",
            lambda m: "/".join(
                _f(g(m, "timing", "latency_s", k), 1e3) for k in ("p50", "p99", "max")
            ),
        ),
        (
            "samples without command",
            lambda m: _f(g(m, "timing", "sensor_samples_without_command"), fmt="%d"),
        ),
        ("tripped (latched at the end)", lambda m: _trip_cell(g(m, "faults"))),
        (
            "safe-voltage spans / time [s]",
            lambda m: (
                "%d / %s"
                % (g(m, "faults", "safe_voltage_spans"), _f(g(m, "faults", "safe_voltage_s")))
            ),
        ),
    ]
    rows = [["run"] + [m.get("label", "") for m in records]]
    for name, fn in spec:
        vals = []
        for m in records:
            try:
                vals.append(fn(m))
            except (KeyError, TypeError, IndexError):
                vals.append("-")
        rows.append([name] + vals)
    return rows


def format_table(records: Sequence[Dict[str, Any]], cutoff_hz: Optional[float] = None) -> str:
    """The summary table as plain text: one row per figure, one column per run."""
    rows = table_rows(records)
    if cutoff_hz is None and records:
        cutoff_hz = records[0].get("valve", {}).get("cutoff_hz")
    if cutoff_hz:
        for r in rows:
            r[0] = r[0].replace("cut-off", "%g Hz" % cutoff_hz)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = []
    for k, r in enumerate(rows):
        lines.append(
            "  ".join(
                c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))
            ).rstrip()
        )
        if k == 0:
            lines.append("-" * len(lines[0]))
    return "\n".join(lines)


def _jsonable(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "item") and callable(x.item):  # numpy scalars
        return _jsonable(x.item())
    return x


def write_json(path, records: Sequence[Dict[str, Any]]) -> Path:
    """One record per run (NaN written as null)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(_jsonable(list(records)), indent=2, default=str))
    return p


def write_report(path, records: Sequence[Dict[str, Any]], figures: Sequence[Path] = ()) -> Path:
    """A single report file: ``.html`` (self-contained, figures embedded as data URIs) or ``.md``
    (Markdown; figures linked relative to the report's folder)."""
    from .plots import FIGURES

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    rows = table_rows(records)
    notes = [(m.get("label", ""), n) for m in records for n in m.get("notes", [])]
    sources = [
        (
            m.get("label", ""),
            m.get("window_source", ""),
            m.get("tracking", {}).get("error_source", ""),
            m.get("pressure", {}).get("source", ""),
        )
        for m in records
    ]
    title = "pneumatic-cascade bag analysis"
    if p.suffix.lower() in (".md", ".markdown"):
        out = ["# " + title, ""]
        out.append("| " + " | ".join(rows[0]) + " |")
        out.append("|" + "---|" * len(rows[0]))
        for r in rows[1:]:
            out.append("| " + " | ".join(c.replace("|", "/") for c in r) + " |")
        out.append("")
        for label, w, e, ps in sources:
            out.append(
                "- **%s**: window %s; position error from %s; p̃Δ from %s" % (label, w, e, ps)
            )
        if notes:
            out += ["", "## Notes", ""] + ["- **%s**: %s" % (label, n) for label, n in notes]
        out += ["", "## Figures", ""]
        for f in figures:
            rel = Path(f).resolve()
            try:
                rel = rel.relative_to(p.parent.resolve())
            except ValueError:
                pass
            alt = next((v for k, v in FIGURES.items() if Path(f).name.endswith(k)), Path(f).stem)
            out.append("![%s](%s)" % (alt, rel.as_posix()))
            out.append("")
        p.write_text("\n".join(out) + "\n", encoding="utf-8")
        return p
    e = html.escape
    out = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>%s</title>" % e(title),
        "<style>body{font-family:sans-serif;margin:2em;max-width:1100px}"
        "table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}"
        "td:first-child,th:first-child{text-align:left}img{max-width:100%}</style></head><body>",
        "<h1>%s</h1>" % e(title),
        "<table><tr>" + "".join("<th>%s</th>" % e(c) for c in rows[0]) + "</tr>",
    ]
    for r in rows[1:]:
        out.append("<tr>" + "".join("<td>%s</td>" % e(c) for c in r) + "</tr>")
    out.append("</table><ul>")
    for label, w, es, ps in sources:
        out.append(
            "<li><b>%s</b>: window %s; position error from %s; p̃Δ from %s</li>"
            % (e(label), e(w), e(es), e(ps))
        )
    out.append("</ul>")
    if notes:
        out.append(
            "<h2>Notes</h2><ul>"
            + "".join("<li><b>%s</b>: %s</li>" % (e(a), e(b)) for a, b in notes)
            + "</ul>"
        )
    out.append("<h2>Figures</h2>")
    for f in figures:
        data = base64.b64encode(Path(f).read_bytes()).decode("ascii")
        out.append("<p><img alt='%s' src='data:image/png;base64,%s'></p>" % (e(Path(f).name), data))
    out.append("</body></html>")
    p.write_text("\n".join(out), encoding="utf-8")
    return p
