"""The configuration schema: every parameter of one axis, its unit, default and validity rule.

One axis is described by YAML files in ``config/`` in the standard ROS 2 params-file format::

    /**:                      # or a node name, e.g. cascade_controller:
      ros__parameters:
        plant:
          mass_kg: 1.0
        controller:
          kd_n_s_per_m: 1500.0

The same files drive the ROS nodes (``--ros-args --params-file``; nested keys become the dotted
parameter names ``plant.mass_kg``) and the offline simulation (:func:`load_config`). Every section
below is a frozen dataclass; the field metadata holds the unit, a one-line description and the
validity rule (a valid interval, e.g. ``(0, 1e7]``, with the reason it ends there, or choices),
and nothing else in the project re-states them. Rules between keys (the sampled loop's limits
against the control period, the valve's voltage range) are in :func:`_cross_checks`.

Defaults reproduce the seed paper's simulation with the friction working set of docs/MODEL.md
(σ1 lowered to the dissipativity bound), and the *tuned* 1 kHz controller
(config/controller.yaml documents the difference to the paper-faithful preset).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterable, Mapping, Optional, Sequence, Tuple


class ConfigError(ValueError):
    """A bad configuration value; the message names the key and the value."""


_INTERVAL = re.compile(r"^\s*([\[(])\s*([^,\s]+)\s*,\s*([^,\s]+)\s*([\])])\s*$")


@dataclass(frozen=True)
class Bounds:
    """The valid interval of one number, e.g. ``(0, 1e7]``, and why it ends there."""

    text: str  # as written: "(0, 1e7]"
    lo: float
    hi: float
    lo_open: bool
    hi_open: bool
    why: str

    @classmethod
    def parse(cls, text: str, why: str, kind: type = float) -> "Bounds":
        m = _INTERVAL.match(text)
        if m is None or not why:
            raise ValueError(f"bad interval {text!r} (or no reason given)")
        lo, hi = kind(float(m.group(2))), kind(float(m.group(3)))
        if not lo < hi:
            raise ValueError(f"empty interval {text!r}")
        return cls(text.strip(), lo, hi, m.group(1) == "(", m.group(4) == ")", why)

    @property
    def closed(self) -> bool:
        return not (self.lo_open or self.hi_open)

    def violation(self, x, unit: str = "") -> str:
        """Empty if ``x`` lies inside, else what it must be, the interval and the reason."""
        u = f" {unit}" if unit and unit != "-" else ""
        lo_txt, hi_txt = self.text[1:-1].split(",")
        if x < self.lo or (self.lo_open and x == self.lo):
            need = f"{'>' if self.lo_open else '>='} {lo_txt.strip()}"
        elif x > self.hi or (self.hi_open and x == self.hi):
            need = f"{'<' if self.hi_open else '<='} {hi_txt.strip()}"
        else:
            return ""
        return f"must be {need}{u} (valid {self.text}{u}: {self.why})"


#: Rules that are not intervals (checked by name in :func:`coerce`).
NAMED_RULES = ("node_name",)


def _param(
    default, unit: str, doc: str, check: Optional[str] = None, why: str = "", choices: Tuple = ()
):
    """A schema field: unit, doc, the valid interval ``check`` (e.g. ``"(0, 1e7]"``) with ``why``
    it ends there, a rule of :data:`NAMED_RULES`, or ``choices``."""
    bounds = None
    if check is not None and check not in NAMED_RULES:
        bounds = Bounds.parse(check, why, int if type(default) is int else float)
        if bounds.violation(default):
            raise ValueError(f"default {default!r} outside {check}")
    return field(
        default=default,
        metadata={
            "unit": unit,
            "doc": doc,
            "check": check,
            "why": why,
            "bounds": bounds,
            "choices": choices,
        },
    )


# Intervals shared by several keys: (interval, why it ends there).
_VOLTS = ("[-15, 15]", "proportional valves take 0-10 V or ±10 V; ±15 V are the supply rails")
_VOLT_SPAN = ("(0, 30]", "at most the span of a ±15 V input")
_TEMPERATURE = (
    "[200, 400]",
    "-73..127 °C, beyond the rating of standard pneumatic seals (about -20..80 °C)",
)
_PRESSURE_ABS = ("(0, 3e6]", "1.5 x the highest supply pressure (20 bar)")
_PRESSURE_ERR = (
    "[0, 2e6]",
    "at most the highest supply pressure: beyond it no pressure difference can reach it",
)
_LENGTH = ("[0, 10]", "within the longest stroke (10 m, rodless cylinders)")
_LENGTH_SPAN = ("[0, 5]", "half the longest stroke (10 m)")
_SPEED = ("[-10, 10]", "pneumatic pistons run at most a few m/s (end-cushioning limit)")
_FORCE = ("[-2e5, 2e5]", "the largest ISO 15552 cylinder (320 mm bore) gives 130 kN at 16 bar")
_FORCE_MAG = ("[0, 2e5]", _FORCE[1])
_MASS = (
    "[1e-3, 1e4]",
    "from a bare miniature piston (1 g) to 10 t, beyond any load a pneumatic cylinder moves",
)
_RATE = (
    "[10, 1e5]",
    "below 10 Hz the period is longer than the chambers' pressure transients; "
    "above 100 kHz shorter than any valve or sensor responds",
)
_TIMEOUT = ("(0, 60]", "a watchdog that waits more than a minute protects nothing")
_DURATION = ("(0, 86400]", "at most a day (the offline time series is kept in memory)")
_DURATION0 = ("[0, 86400]", _DURATION[1])
_LOOP_DELAY = ("[0, 0.1]", "100 control periods at 1 kHz: a loop that late is broken, not delayed")
_TICKS = ("[1, 10000]", "10 000 control periods, 10 s at 1 kHz")


# Sampled-loop limits between keys (checked in _cross_checks, shown in the docs of the keys).
#: K_D·T_s/M̂ at most this: the law's mechanical pole K_D/M̂ at most two decades above the sample
#: rate (the tuned default sits at 5: its pole already lies beyond the sample rate).
KD_TS_PER_MASS_MAX = 100.0
#: λ·T_s at most this: the sliding surface's error pole λ no faster than the sample rate.
LAMBDA_TS_MAX = 1.0
#: kp·T_s at most this: the sampled pressure loop (an integrator under ZOH) is unstable beyond 2.
KP_PRESSURE_TS_MAX = 2.0


@dataclass(frozen=True)
class CylinderParams:
    """Double-acting cylinder geometry (paper §2.1, §5)."""

    area_m2: float = _param(
        4.19e-4,
        "m^2",
        "piston area A (both sides)",
        "[1e-6, 0.1]",
        "from a 1.2 mm bore to beyond the largest ISO 15552 bore (320 mm, 0.08 m²)",
    )
    stroke_m: float = _param(
        1.0, "m", "stroke L", "[1e-3, 10]", "1 mm short-stroke to 10 m rodless cylinders"
    )
    dead_volume_1_m3: float = _param(
        1.96e-6,
        "m^3",
        "dead volume V10 of chamber 1 (y = 0 end)",
        "[1e-9, 0.01]",
        "1 mm³ of port to 10 l of tubing per chamber",
    )
    dead_volume_2_m3: float = _param(
        4.91e-6,
        "m^3",
        "dead volume V20 of chamber 2 (y = L end)",
        "[1e-9, 0.01]",
        "1 mm³ of port to 10 l of tubing per chamber",
    )


@dataclass(frozen=True)
class GasParams:
    """Air properties (paper §5)."""

    heat_ratio: float = _param(
        1.4, "-", "r = cp/cv", "[1, 1.67]", "1 (isothermal) to 5/3 (monatomic gas)"
    )
    gas_constant_j_per_kg_k: float = _param(
        286.9,
        "J/(kg K)",
        "specific gas constant R of air",
        "[100, 4200]",
        "heavy gases to hydrogen (4124)",
    )
    temperature_k: float = _param(293.15, "K", "supply (and chamber) temperature T", *_TEMPERATURE)
    supply_pressure_pa: float = _param(
        7.0e5,
        "Pa abs",
        "supply pressure p_s",
        "(0, 2e6]",
        "20 bar abs, above the 16 bar rating of pneumatic valves",
    )
    atmosphere_pressure_pa: float = _param(
        1.013e5,
        "Pa abs",
        "exhaust (atmosphere) pressure p_atm",
        "[3e4, 2e5]",
        "9 km altitude to a throttled exhaust line",
    )


@dataclass(frozen=True)
class ValveParams:
    """5/3 proportional valve, ISO 6358 flow per metering edge (docs/MODEL.md §3)."""

    sonic_conductance_m3_per_s_pa: float = _param(
        2.75e-8,
        "m^3/(s Pa)",
        "sonic conductance C of one metering edge at full opening",
        "(0, 1e-6]",
        "100 dm³/(s bar), above the largest proportional valves",
    )
    critical_ratio: float = _param(
        0.3, "-", "critical pressure ratio b", "(0, 1)", "a pressure ratio (ISO 6358)"
    )
    laminar_ratio: float = _param(
        0.999,
        "-",
        "pressure ratio where the laminar branch starts",
        "(0, 1)",
        "a pressure ratio (ISO 6358)",
    )
    reference_density_kg_m3: float = _param(
        1.185,
        "kg/m^3",
        "ISO 8778 reference density rho0",
        "[0.5, 2]",
        "air at 0.4-1.7 bar around room temperature",
    )
    reference_temperature_k: float = _param(
        293.15, "K", "ISO 8778 reference temperature T0", *_TEMPERATURE
    )
    null_voltage_v: float = _param(5.0, "V", "voltage of the closed mid position U0", *_VOLTS)
    voltage_min_v: float = _param(0.0, "V", "lowest valve input voltage", *_VOLTS)
    voltage_max_v: float = _param(10.0, "V", "highest valve input voltage", *_VOLTS)
    full_opening_v: float = _param(
        5.0, "V", "|U - U0| at which the edge is fully open", *_VOLT_SPAN
    )
    dead_zone_v: float = _param(
        0.0, "V", "spool overlap: no flow for |U - U0| <= dead_zone_v", "[0, 30]", _VOLT_SPAN[1]
    )
    polarity: int = _param(
        1,
        "-",
        "+1: U > U0 fills chamber 1; -1 if the ports are wired the other way",
        choices=(1, -1),
    )
    spool_dynamics: bool = _param(
        False, "-", "second-order lag from U to spool opening (plant only)"
    )
    spool_bandwidth_hz: float = _param(
        100.0,
        "Hz",
        "spool natural frequency",
        "(0, 1000]",
        "above the fastest servo valves (a few hundred Hz)",
    )
    spool_damping: float = _param(
        0.7,
        "-",
        "spool damping ratio",
        "(0, 10]",
        "beyond ζ = 10 the lag is two separate first-order poles",
    )


@dataclass(frozen=True)
class FrictionParams:
    """LuGre friction of the plant (Canudas de Wit 1995; docs/MODEL.md §4); the controller
    ignores it."""

    sigma0_n_per_m: float = _param(
        1.0e6,
        "N/m",
        "bristle stiffness σ0",
        "(0, 1e9]",
        "above identified LuGre stiffnesses (1e4-1e8 N/m)",
    )
    sigma1_n_s_per_m: float = _param(
        150.0,
        "N s/m",
        "bristle damping σ1 (≤ σ2 F_C/(F_S-F_C) = 180)",
        "[0, 1e5]",
        "1 m/s of bristle rate would give 100 kN",
    )
    sigma2_n_s_per_m: float = _param(
        60.0,
        "N s/m",
        "viscous coefficient σ2",
        "[0, 1e5]",
        "1 m/s would give 100 kN, above any cylinder's force",
    )
    coulomb_n: float = _param(30.0, "N", "Coulomb force F_C", *_FORCE_MAG)
    static_n: float = _param(40.0, "N", "static (break-away) force F_S ≥ F_C", *_FORCE_MAG)
    stribeck_velocity_m_s: float = _param(
        0.02, "m/s", "Stribeck velocity v_s", "(0, 10]", _SPEED[1]
    )
    enabled: bool = _param(True, "-", "false: frictionless plant (ideal case of the paper)")


@dataclass(frozen=True)
class ModelParams:
    """The controller's model of the axis, identified on the axis itself (``pneumatic-cascade
    identify`` writes this section): the friction the compensation uses and the valve map the
    law inverts. The plant's ``friction`` and ``valve`` sections stay unknown to the controller
    when ``friction_compensation`` / ``valve_map`` say so (docs/MODEL.md §5.3, §5.8)."""

    friction_compensation: str = _param(
        "none",
        "-",
        "none: the law knows no friction (the paper); stribeck: add the steady-state friction "
        "of the identified Stribeck curve at the reference velocity to the desired force; "
        "lugre: add the force of a LuGre observer driven by the reference velocity",
        choices=("none", "stribeck", "lugre"),
    )
    coulomb_n: float = _param(0.0, "N", "identified Coulomb force F_C", *_FORCE_MAG)
    static_n: float = _param(
        0.0, "N", "identified static (break-away) force F_S ≥ F_C", *_FORCE_MAG
    )
    stribeck_velocity_m_s: float = _param(
        0.01, "m/s", "identified Stribeck velocity v_s", "(0, 10]", _SPEED[1]
    )
    viscous_n_s_per_m: float = _param(
        0.0,
        "N s/m",
        "identified viscous coefficient σ2",
        "[0, 1e5]",
        "1 m/s would give 100 kN, above any cylinder's force",
    )
    sigma0_n_per_m: float = _param(
        1.0e6,
        "N/m",
        "identified bristle stiffness σ0 (lugre)",
        "(0, 1e9]",
        "above identified LuGre stiffnesses (1e4-1e8 N/m)",
    )
    sigma1_n_s_per_m: float = _param(
        0.0,
        "N s/m",
        "identified bristle damping σ1 (lugre)",
        "[0, 1e5]",
        "1 m/s of bristle rate would give 100 kN",
    )
    friction_velocity_band_m_s: float = _param(
        0.02,
        "m/s",
        "stribeck: below this reference speed the compensation fades linearly to zero: at a "
        "reversal the friction turns over through presliding, within about "
        "sqrt(6·F_C·|ÿ_d|/σ0) (18 mm/s in the paper scenario), not in one step",
        "[0, 1]",
        "a band wider than 1 m/s is no longer a reversal",
    )
    compensation_fraction: float = _param(
        1.0,
        "-",
        "share of the identified friction force the law adds (1: all of it)",
        "[0, 1.5]",
        "beyond 1.5 x the identified force the compensation itself drives the error",
    )
    valve_map: str = _param(
        "nominal",
        "-",
        "nominal: the law inverts the valve section (data sheet); identified: the valve_* "
        "keys of this section",
        choices=("nominal", "identified"),
    )
    valve_sonic_conductance_m3_per_s_pa: float = _param(
        2.75e-8,
        "m^3/(s Pa)",
        "identified sonic conductance C of one metering edge at full opening",
        "(0, 1e-6]",
        "100 dm³/(s bar), above the largest proportional valves",
    )
    valve_critical_ratio: float = _param(
        0.3, "-", "identified critical pressure ratio b", "(0, 1)", "a pressure ratio (ISO 6358)"
    )
    valve_null_voltage_v: float = _param(
        5.0, "V", "identified voltage of the closed mid position U0", *_VOLTS
    )
    valve_dead_zone_v: float = _param(
        0.0, "V", "identified spool overlap", "[0, 30]", _VOLT_SPAN[1]
    )
    mass_kg: float = _param(
        0.0,
        "kg",
        "identified moving mass; the law keeps controller.mass_estimate_kg as M̂ (and its "
        "stability margins), see mass_feedforward; 0 = not identified",
        "[0, 1e4]",
        "10 t, beyond any pneumatic axis",
    )
    mass_feedforward: bool = _param(
        False,
        "-",
        "add (mass_kg - M̂)·ÿ_d to the desired force: the inertia M̂ does not carry, as a pure "
        "feedforward of the reference (the feedback gains, M̂ among them, stay as tuned)",
    )


@dataclass(frozen=True)
class PlantParams:
    """Moving load, end stops, initial state and integrator of the simulated plant."""

    mass_kg: float = _param(1.0, "kg", "piston + payload mass M of the plant", *_MASS)
    external_force_n: float = _param(
        0.0, "N", "external force on the piston, positive along +y", *_FORCE
    )
    end_stop_stiffness_n_per_m: float = _param(
        1.0e7,
        "N/m",
        "end-stop contact stiffness",
        "(0, 1e10]",
        "above steel-on-steel contact stiffness",
    )
    end_stop_damping_n_s_per_m: float = _param(
        2.0e3, "N s/m", "end-stop contact damping", "[0, 1e6]", "1 m/s of impact would give 1 MN"
    )
    initial_position_m: float = _param(0.5, "m", "y(0)", *_LENGTH)
    initial_velocity_m_s: float = _param(0.0, "m/s", "dy/dt(0)", *_SPEED)
    initial_pressure_1_pa: float = _param(4.0e5, "Pa abs", "p1(0)", *_PRESSURE_ABS)
    initial_pressure_2_pa: float = _param(4.0e5, "Pa abs", "p2(0)", *_PRESSURE_ABS)
    max_substep_s: float = _param(
        5.0e-4,
        "s",
        "largest integrator sub-step inside one hold interval",
        "(0, 0.01]",
        "beyond 10 ms the sub-step no longer resolves the "
        "chamber and piston dynamics (the stiffness guard adds steps, "
        "not accuracy)",
    )


@dataclass(frozen=True)
class ControllerParams:
    """Cascade controller, paper eqs. (12)-(21), and the valve-map inversion
    (docs/MODEL.md §2.8, §3.4)."""

    control_rate_hz: float = _param(1000.0, "Hz", "sample rate of the controller (ZOH)", *_RATE)
    mass_estimate_kg: float = _param(
        0.3, "kg", "M̂, the mass the law assumes (0.3 kg in the paper)", *_MASS
    )
    kd_n_s_per_m: float = _param(
        1500.0,
        "N s/m",
        f"K_D of the Slotine-Li law (16); also K_D·T_s/M̂ ≤ {KD_TS_PER_MASS_MAX:g}",
        "(0, 1e7]",
        "1 mm/s of sliding error would demand 10 kN, a 160 mm bore's force at 6 bar",
    )
    lambda_per_s: float = _param(
        60.0,
        "1/s",
        f"λ of the sliding variable (17); also λ·T_s ≤ {LAMBDA_TS_MAX:g}",
        "(0, 1e4]",
        "an error pole at 1.6 kHz, beyond any valve's bandwidth",
    )
    k_pa_per_s: float = _param(
        5.0e6,
        "Pa/s",
        "switching gain k of the sliding-mode law (21)",
        "(0, 1e10]",
        "100 bar per ms, beyond any pressure rate a valve drives",
    )
    boundary_layer_pa: float = _param(
        5.0e3, "Pa", "Φ: sat(p̃Δ/Φ) instead of sgn; 0 = sgn (paper)", *_PRESSURE_ERR
    )
    kp_pressure_per_s: float = _param(
        0.0,
        "1/s",
        f"optional proportional pressure term -kp·p̃Δ; also kp·T_s ≤ {KP_PRESSURE_TS_MAX:g}",
        "[0, 1e5]",
        "kp·T_s ≤ 1 at the highest control rate (the sampled pressure loop is unstable beyond 2)",
    )
    reaching_rate_per_s: float = _param(
        0.0,
        "1/s",
        "q: a proportional reaching rate -q·(p̃Δ - Φ·sat(p̃Δ/Φ)) outside the boundary layer "
        f"(none inside it); also (kp + q)·T_s ≤ {KP_PRESSURE_TS_MAX:g}",
        "[0, 1e5]",
        "(kp + q)·T_s ≤ 1 at the highest control rate, as kp",
    )
    coupling_term: bool = _param(
        True, "-", "include the -A·s term of (21) (numerically negligible in SI)"
    )
    acceleration_source: str = _param(
        "reference",
        "-",
        "ÿ for dṗΔd/dt: measured (plant/sensor value, paper), model (A·pΔ/M̂), reference (ÿ_d), "
        "differentiator (filtered dẏ/dt)",
        choices=("measured", "model", "reference", "differentiator"),
    )
    acceleration_filter_hz: float = _param(
        100.0,
        "Hz",
        "bandwidth of the differentiator (acceleration_source = differentiator)",
        "(0, 1e5]",
        "at most the highest control rate",
    )
    pressure_demand_limit: bool = _param(
        True, "-", "clamp pΔd to ±(p_s - p_atm) and hold its derivative while clamped"
    )
    g_min_pa_per_s: float = _param(
        1.0,
        "Pa/s",
        "singularity guard of the valve-map inversion (§3.4)",
        "(0, 1e6]",
        "10 bar/s: a larger guard overrides real flow gains",
    )
    safe_voltage_v: float = _param(
        5.0, "V", "voltage commanded on stale or invalid data (valve null)", *_VOLTS
    )
    sensor_timeout_s: float = _param(
        0.01,
        "s",
        "sensor sample older than this: safe voltage; at least one control period",
        *_TIMEOUT,
    )
    reference_timeout_s: float = _param(
        0.05,
        "s",
        "reference older than this: safe voltage (until then it is extrapolated to the "
        "sensor stamp with its derivatives; 50 ms of a 2 rad/s sinusoid extrapolate to 2 µm); at "
        "least one control period",
        *_TIMEOUT,
    )
    max_following_error_m: float = _param(
        0.0,
        "m",
        "ROS node: |y - y_d| beyond this latches the safe voltage until the controller is "
        "re-activated (a servo drive's following-error trip); 0 = off",
        *_LENGTH,
    )
    delay_compensation: bool = _param(
        False,
        "-",
        "predict y and ẏ over the loop delay τ (finite-difference ÿ) and evaluate the "
        "reference at t + τ before the law runs (not in the paper); τ = the sample's age when the "
        "ROS node computes + delay_compensation_extra_s, offline simulation.command_delay_s",
    )
    delay_compensation_mode: str = _param(
        "kinematic",
        "-",
        "kinematic: predict y and ẏ over τ = the sample's age + delay_compensation_extra_s "
        "(constant finite-difference ÿ); full_state: the valve side acts on each command at "
        "its next sample (simulator.actuation = next_sample, or a driver's I/O cycle), so τ is "
        "one control period (whole periods more for a command computed late), and the law acts "
        "on y, ẏ, p1, p2 predicted over it with the "
        "command in force, the chamber equations (2), (3) and the controller's valve map "
        "(docs/MODEL.md §5.4)",
        choices=("kinematic", "full_state"),
    )
    delay_compensation_extra_s: float = _param(
        1.0e-4,
        "s",
        "ROS node: the loop delay after the controller publishes (transport to the "
        "valve), added to the measured sample age",
        *_LOOP_DELAY,
    )
    delay_compensation_max_s: float = _param(
        3.0e-3,
        "s",
        "longest horizon τ the state is predicted over (an older sample is predicted this far)",
        "(0, 0.1]",
        _LOOP_DELAY[1],
    )
    gain_ramp_s: float = _param(
        0.1,
        "s",
        "a live change of the gains (cascade: M̂, K_D, λ, k, Φ, kp, q; pid: kp, ki, kd, "
        "kp_pressure) moves them linearly from the values in force to the new ones over this "
        "time, starting at the next sample (bumpless); 0 = at the next sample",
        "[0, 1]",
        "a ramp longer than a second is a gain schedule, not a gain change",
    )


@dataclass(frozen=True)
class PidParams:
    """Baseline PID on position (+ optional pressure feedforward), same interface as the cascade."""

    kp_v_per_m: float = _param(
        600.0,
        "V/m",
        "proportional gain",
        "[0, 1e6]",
        "10 µm of error (a fine encoder's step) would span 10 V",
    )
    ki_v_per_m_s: float = _param(
        200.0, "V/(m s)", "integral gain", "[0, 1e8]", "10 µm of error would sweep 10 V in 10 ms"
    )
    kd_v_s_per_m: float = _param(
        40.0,
        "V s/m",
        "derivative gain (on measured velocity error)",
        "[0, 1e4]",
        "1 mm/s of velocity error would span 10 V",
    )
    integral_limit_v: float = _param(
        2.0, "V", "anti-wind-up clamp of the integral term", "[0, 30]", _VOLT_SPAN[1]
    )
    pressure_feedforward: bool = _param(
        False, "-", "add M̂·ÿ_d/A pressure feedforward through a pressure loop"
    )
    kp_pressure_v_per_pa: float = _param(
        1.0e-5,
        "V/Pa",
        "pressure-loop gain when feedforward is on",
        "[0, 0.01]",
        "1 kPa of pressure error would span 10 V",
    )


@dataclass(frozen=True)
class TrajectoryParams:
    """Reference trajectory (pneumatic_cascade.core.trajectory.make_trajectory)."""

    type: str = _param(
        "sinusoid",
        "-",
        "sinusoid | point_to_point | filtered_step | velocity_passes",
        choices=("sinusoid", "point_to_point", "filtered_step", "velocity_passes"),
    )
    center_m: float = _param(0.5, "m", "sinusoid centre (mid-stroke)", *_LENGTH)
    amplitude_m: float = _param(0.45, "m", "sinusoid amplitude (paper: 0.45 m)", *_LENGTH_SPAN)
    omega_rad_s: float = _param(
        2.0,
        "rad/s",
        "sinusoid angular frequency (paper: 2 rad/s)",
        "(0, 1000]",
        "160 Hz, beyond the valve's and the axis' bandwidth",
    )
    phase_rad: float = _param(
        0.0, "rad", "sinusoid phase", "[-6.2832, 6.2832]", "one period either way"
    )
    soft_start_s: float = _param(
        2.0,
        "s",
        "C³ blend from the current position at rest into the sinusoid; 0 = none",
        *_DURATION0,
    )
    start_m: float = _param(0.5, "m", "point-to-point / step start position", *_LENGTH)
    goal_m: float = _param(0.8, "m", "point-to-point / step goal position", *_LENGTH)
    move_time_s: float = _param(1.0, "s", "point-to-point move time", *_DURATION)
    t_step_s: float = _param(0.5, "s", "filtered step time", *_DURATION0)
    time_constant_s: float = _param(0.05, "s", "filtered step time constant", *_DURATION)
    # velocity_passes (pneumatic_cascade.core.trajectory.VelocityPasses; the identification
    # experiments of pneumatic_cascade.ident.experiments set them)
    pass_center_m: float = _param(
        0.5, "m", "velocity passes: centre of the band the passes run in", *_LENGTH
    )
    pass_length_min_m: float = _param(
        0.6, "m", "velocity passes: length of the first (slowest) pass", "(0, 10]", _LENGTH[1]
    )
    pass_length_max_m: float = _param(
        0.6, "m", "velocity passes: length of the last pass = the band width", "(0, 10]", _LENGTH[1]
    )
    pass_speed_min_m_s: float = _param(
        0.003, "m/s", "velocity passes: speed of the first pass", "(0, 10]", _SPEED[1]
    )
    pass_speed_max_m_s: float = _param(
        0.3,
        "m/s",
        "velocity passes: speed of the last pass (log-spaced between)",
        "(0, 10]",
        _SPEED[1],
    )
    pass_count: int = _param(
        8,
        "-",
        "velocity passes: number of speeds, each forward and back",
        "[1, 1000]",
        "a thousand passes last hours",
    )
    pass_cruise_max_s: float = _param(
        3.0,
        "s",
        "velocity passes: longest constant-velocity segment (shortens slow passes)",
        *_DURATION,
    )
    pass_acceleration_m_s2: float = _param(
        2.0, "m/s^2", "velocity passes: peak acceleration of the ramps", "(0, 1e4]", "1000 g"
    )
    pass_dwell_s: float = _param(0.5, "s", "velocity passes: rest after every pass", *_DURATION0)
    margin_m: float = _param(0.01, "m", "minimum clearance to the end stops", *_LENGTH_SPAN)
    v_max_m_s: float = _param(
        2.0, "m/s", "velocity limit of the axis for the feasibility check", "(0, 10]", _SPEED[1]
    )
    a_max_m_s2: float = _param(
        50.0, "m/s^2", "acceleration limit for the feasibility check", "(0, 1e4]", "1000 g"
    )
    publish_every_ticks: int = _param(
        10,
        "-",
        "ROS trajectory node: one reference message every this many control periods",
        *_TICKS,
    )
    wait_for_controller: bool = _param(
        True,
        "-",
        "ROS trajectory node: start only when a controller (a node that subscribes "
        "reference and publishes valve_command) is discovered and every reference subscription is "
        "matched (else the reference runs ahead of a controller that does not see it yet)",
    )
    preview_points: int = _param(
        20,
        "-",
        "ROS trajectory node: points per reference message, one control period apart from "
        "the message stamp on (>= publish_every_ticks; the points beyond bridge a late message)",
        *_TICKS,
    )


@dataclass(frozen=True)
class SimulatorParams:
    """ROS plant-simulator node: publishing, command watchdog, sensor imperfections."""

    publish_rate_hz: float = _param(
        1000.0, "Hz", "sensor publish (and integration hold) rate", *_RATE
    )
    command_timeout_s: float = _param(
        0.05,
        "s",
        "no valve command for this long: valve to null; at least one control period",
        *_TIMEOUT,
    )
    actuation: str = _param(
        "next_sample",
        "-",
        "when a valve command acts: on_receive (from its arrival, a causal hold) or "
        "next_sample (from the first sample instant after its arrival, as synchronous I/O "
        "latches outputs: a command computed in time acts exactly one period after its "
        "sample, the delay controller.delay_compensation_mode = full_state predicts)",
        choices=("on_receive", "next_sample"),
    )
    position_noise_m: float = _param(0.0, "m", "white noise std of the position sensor", *_LENGTH)
    velocity_noise_m_s: float = _param(
        0.0, "m/s", "white noise std of the velocity signal", "[0, 10]", _SPEED[1]
    )
    pressure_noise_pa: float = _param(
        0.0, "Pa", "white noise std of each pressure sensor", *_PRESSURE_ERR
    )
    position_quantum_m: float = _param(
        0.0, "m", "position quantisation step (encoder), 0 = none", *_LENGTH
    )
    pressure_quantum_pa: float = _param(
        0.0, "Pa", "pressure quantisation step (ADC), 0 = none", *_PRESSURE_ERR
    )
    position_bias_m: float = _param(
        0.0,
        "m",
        "constant offset added to the position signal (zero error of the sensor)",
        "[-10, 10]",
        _LENGTH[1],
    )
    pressure1_bias_pa: float = _param(
        0.0,
        "Pa",
        "constant offset added to the chamber 1 pressure signal (transducer zero offset)",
        "[-2e6, 2e6]",
        _PRESSURE_ERR[1],
    )
    pressure2_bias_pa: float = _param(
        0.0,
        "Pa",
        "constant offset added to the chamber 2 pressure signal (transducer zero offset)",
        "[-2e6, 2e6]",
        _PRESSURE_ERR[1],
    )
    sensor_delay_s: float = _param(
        0.0,
        "s",
        "transport delay of every sensor stream",
        "[0, 1]",
        "a sensor a second late is a dead sensor (the timeouts trip)",
    )
    noise_seed: int = _param(
        1, "-", "seed of the sensor noise generator", "[0, 4294967295]", "a 32-bit seed"
    )
    commander_node: str = _param(
        "cascade_controller",
        "-",
        "the only node whose valve_command is applied (a relative name "
        "resolves in the simulator's namespace; pneumatic_cascade.core.commander)",
        "node_name",
    )


@dataclass(frozen=True)
class RecorderParams:
    """MCAP bag recorder node."""

    output_path: str = _param(
        "runs/latest", "-", "bag directory (rosbag2 layout, metadata.yaml + .mcap)"
    )
    chunk_size_bytes: int = _param(
        32768,
        "B",
        "MCAP chunk size: what a crash can lose at most",
        "[1024, 1073741824]",
        "1 KiB (all index) to 1 GiB (a crash loses it whole)",
    )
    compression: str = _param("none", "-", "chunk compression", choices=("none", "zstd", "lz4"))


@dataclass(frozen=True)
class SimulationParams:
    """Offline closed-loop run (pneumatic-cascade simulate / sweep)."""

    duration_s: float = _param(10.0, "s", "simulated time", *_DURATION)
    controller: str = _param(
        "cascade",
        "-",
        "cascade | pid | excitation (open-loop identification, pneumatic_cascade.ident.excitation)",
        choices=("cascade", "pid", "excitation"),
    )
    start_on_reference: bool = _param(
        False, "-", "start the plant on the reference (y, dy/dt, z = z_ss) instead of at rest"
    )
    window_start_s: float = _param(
        2.0, "s", "start of the steady-state statistics window", *_DURATION0
    )
    window_periods: float = _param(
        2.0,
        "-",
        "window length in periods of the sinusoid (≥ 2)",
        "(0, 1e4]",
        "a window of 10 000 periods is the whole run",
    )
    log_decimation: int = _param(
        1,
        "-",
        "keep every n-th control tick in the time series",
        "[1, 1000000]",
        "one row per 1000 s at 1 kHz",
    )
    command_delay_s: float = _param(
        0.0, "s", "sensor-sample-to-valve delay of the loop (computation + transport)", *_LOOP_DELAY
    )
    sensor_model: bool = _param(
        False,
        "-",
        "the controller sees the sensor model of section simulator (delay, noise, bias, "
        "quantisation) and the velocity of estimator.velocity_source instead of the true state",
    )


@dataclass(frozen=True)
class EstimatorParams:
    """Velocity of the sampling side (plant_simulator, valve_driver, offline with
    ``simulation.sensor_model``): the sensor's velocity signal, or estimated from the position."""

    velocity_source: str = _param(
        "auto",
        "-",
        "auto: sensor where the sampling side has a velocity signal (plant_simulator, offline), "
        "kalman where it reads position only (valve_driver); "
        "sensor: the simulated velocity signal (a simulated axis only); kalman: Kalman filter on "
        "[y, dy/dt, unexplained acceleration] with the pneumatic force A·(p1 - p2)/mass_kg as "
        "input (the choice); difference: first-order low-pass filtered backward difference of "
        "the position (model-free fallback); pneumatic_cascade.core.estimator, "
        "docs/decisions/velocity-estimator.md",
        choices=("auto", "sensor", "kalman", "difference"),
    )
    cutoff_hz: float = _param(
        400.0,
        "Hz",
        "bandwidth of the filtered difference (velocity_source = difference)",
        "(0, 1e5]",
        "at most the highest sample rate",
    )
    mass_kg: float = _param(
        1.0,
        "kg",
        "moving mass (piston + payload) of the Kalman filter's model, set by the user to the "
        "axis' mass (velocity_source = kalman); not the controller's mass_estimate_kg",
        "(0, 1e4]",
        "10 t, beyond any pneumatic axis",
    )
    force_noise_n: float = _param(
        5.0,
        "N",
        "std of the white force the model does not explain from sample to sample (divided by "
        "mass_kg: the acceleration process noise of the Kalman filter)",
        "(0, 1e6]",
        "beyond the largest cylinder force the model carries no information",
    )
    disturbance_noise_n_per_sqrt_s: float = _param(
        100.0,
        "N/sqrt(s)",
        "random-walk intensity of the disturbance force state (friction, load), Kalman process "
        "noise; a force, so one tuning holds for every mass",
        "(0, 1e7]",
        "a disturbance that changes by 100 kN in 10 ms is no longer a slow one",
    )
    position_noise_m: float = _param(
        2.2e-5,
        "m",
        "std of the position measurement the Kalman filter assumes: sqrt(noise^2 + quantum^2/12)",
        "(0, 1]",
        "a sensor noisier than 1 m measures nothing",
    )


@dataclass(frozen=True)
class DriverParams:
    """valve_driver node: the I/O device, the safety chain (docs: README, hardware guide)."""

    backend: str = _param(
        "sim",
        "-",
        "sim: the plant model behind the hardware interface (dry run); modbus_tcp; modbus_rtu",
        choices=("sim", "modbus_tcp", "modbus_rtu"),
    )
    host: str = _param("127.0.0.1", "-", "Modbus TCP server address (modbus_tcp)")
    port: int = _param(5020, "-", "Modbus TCP port (modbus_tcp)", "[1, 65535]", "a TCP port")
    serial_port: str = _param("/dev/ttyUSB0", "-", "serial device (modbus_rtu)")
    baud_rate: int = _param(
        115200,
        "bit/s",
        "serial line speed (modbus_rtu)",
        "[1200, 4000000]",
        "the range of RS-485 transceivers",
    )
    parity: str = _param("N", "-", "serial parity (modbus_rtu)", choices=("N", "E", "O"))
    stop_bits: int = _param(1, "-", "serial stop bits (modbus_rtu)", "[1, 2]", "1 or 2")
    device_id: int = _param(
        1, "-", "Modbus unit / slave id", "[0, 247]", "the Modbus address range"
    )
    timeout_s: float = _param(
        0.02,
        "s",
        "one Modbus transaction's reply timeout",
        "(0, 10]",
        "a device that needs 10 s per reply cannot close a loop",
    )
    retries: int = _param(
        0,
        "-",
        "retries of a failed transaction within one cycle before the cycle counts as failed",
        "[0, 10]",
        "more retries than this outlast any command timeout",
    )
    max_failed_cycles: int = _param(
        3,
        "-",
        "consecutive failed I/O cycles after which the connection counts as lost (fault)",
        "[1, 1000]",
        "1 s of failures at 1 kHz",
    )
    reconnect_period_s: float = _param(
        1.0, "s", "wait between reconnect attempts after a lost connection", *_TIMEOUT
    )
    read_write_multiple: bool = _param(
        False,
        "-",
        "one read/write-multiple transaction (function 23) per cycle instead of a read and a "
        "write (the device must support it; the inputs then are holding registers)",
    )
    clamp_min_v: float = _param(0.0, "V", "lowest voltage ever written to the valve", *_VOLTS)
    clamp_max_v: float = _param(10.0, "V", "highest voltage ever written to the valve", *_VOLTS)
    slew_rate_v_per_s: float = _param(
        0.0,
        "V/s",
        "largest change of the written voltage per second, 0 = no limit",
        "[0, 1e7]",
        "10 V in 1 µs, faster than any valve amplifier",
    )
    soft_limit_min_m: float = _param(
        0.01,
        "m",
        "soft stroke limit: below it no command that drives further toward 0 is written",
        *_LENGTH,
    )
    soft_limit_max_m: float = _param(
        0.99,
        "m",
        "soft stroke limit: above it no command that drives further toward the stroke end",
        *_LENGTH,
    )
    frozen_cycles: int = _param(
        50,
        "-",
        "a pressure sensor that reads the same value for this many cycles while the valve is "
        "open (and the pressure lies between atmosphere and supply) is frozen (fault); 0 = off",
        "[0, 1000000]",
        "1000 s at 1 kHz",
    )
    frozen_position_cycles: int = _param(
        300,
        "-",
        "the position sensor reads the same value this many cycles while the valve is open "
        "(inside the soft limits): frozen sensor or stuck axis (fault); 0 = off",
        "[0, 1000000]",
        "1000 s at 1 kHz",
    )
    open_threshold_v: float = _param(
        1.0,
        "V",
        "|U - null| above which the valve counts as open for the frozen-sensor check",
        "(0, 15]",
        "within the valve's input range",
    )
    enable_on_start: bool = _param(
        False,
        "-",
        "energise without an enable call once active (emulated I/O only; a real axis is "
        "enabled by the ~/enable service)",
    )
    diagnostics_period_s: float = _param(
        1.0,
        "s",
        "period of the /diagnostics status; a fault and every granted e-stop, reset or enable "
        "publish at once besides",
        "[0.05, 3600]",
        "from 20 Hz (a status per I/O cycle would flood the bag) to an hour",
    )


def _signal_map(name: str, unit: str, doc: str, table, address, dtype, points, limits):
    """One signal's register and scaling: a frozen dataclass ``io_<name>`` (see README)."""
    u = unit.lower().replace("/", "_")
    (r1, v1), (r2, v2) = points
    lo, hi = limits
    num = ("[-1e12, 1e12]", "any finite raw value of a 32-bit register")
    si = ("[-1e9, 1e9]", "a finite value")
    fields = [
        (
            "table",
            str,
            _param(
                table,
                "-",
                "register table: input (function 4) or holding (function 3)",
                choices=("input", "holding"),
            ),
        ),
        ("address", int, _param(address, "-", "first register (0-based)", "[0, 65535]", "16 bit")),
        (
            "data_type",
            str,
            _param(
                dtype,
                "-",
                "int16, uint16 (one register), int32, uint32, float32 (two registers)",
                choices=("int16", "uint16", "int32", "uint32", "float32"),
            ),
        ),
        (
            "word_order",
            str,
            _param(
                "big",
                "-",
                "32-bit types: big = high word first (Modbus convention), little = low first",
                choices=("big", "little"),
            ),
        ),
        ("raw_1", float, _param(float(r1), "-", "calibration point 1: raw value", *num)),
        (f"value_1_{u}", float, _param(float(v1), unit, "calibration point 1: value", *si)),
        ("raw_2", float, _param(float(r2), "-", "calibration point 2: raw value", *num)),
        (f"value_2_{u}", float, _param(float(v2), unit, "calibration point 2: value", *si)),
        (f"min_{u}", float, _param(float(lo), unit, "lowest plausible value", *si)),
        (f"max_{u}", float, _param(float(hi), unit, "highest plausible value", *si)),
        (
            "raw_quantum",
            float,
            _param(
                0.0,
                "-",
                "ADC/DAC step in raw units for the emulator; 0 = one count (integer types), "
                "none (float32)",
                "[0, 1e6]",
                "a step larger than any 16-bit range",
            ),
        ),
    ]
    cls = dataclasses.make_dataclass(f"Io{name.title()}Params", fields, frozen=True)
    cls.__doc__ = doc
    cls.__module__ = __name__  # picklable (the offline sweep's worker processes) by its name
    return cls


# The generic 16-bit analog module: 0-10 V <-> 0-32767 counts; a 1 m potentiometer, 0-10 bar gauge
# transducers (absolute Pa), a 0-10 V valve (config/io_generic16.yaml).
IoPositionParams = _signal_map(
    "position", "m", "Position sensor input.", "input", 0, "int16",
    ((0, 0.0), (32767, 1.0)), (-0.005, 1.005),
)  # fmt: skip
IoPressure1Params = _signal_map(
    "pressure1", "Pa", "Chamber 1 pressure transducer input (absolute pressure).", "input", 1,
    "int16", ((0, 1.013e5), (32767, 11.013e5)), (0.5e5, 11.5e5),
)  # fmt: skip
IoPressure2Params = _signal_map(
    "pressure2", "Pa", "Chamber 2 pressure transducer input (absolute pressure).", "input", 2,
    "int16", ((0, 1.013e5), (32767, 11.013e5)), (0.5e5, 11.5e5),
)  # fmt: skip
IoValveParams = _signal_map(
    "valve", "V", "Valve voltage output (raw = register value, value = volts at the valve).",
    "holding", 0, "int16", ((0, 0.0), (32767, 10.0)), (0.0, 10.0),
)  # fmt: skip


SECTIONS: Dict[str, type] = {
    "cylinder": CylinderParams,
    "gas": GasParams,
    "valve": ValveParams,
    "friction": FrictionParams,
    "model": ModelParams,
    "plant": PlantParams,
    "controller": ControllerParams,
    "pid": PidParams,
    "trajectory": TrajectoryParams,
    "simulation": SimulationParams,
    "simulator": SimulatorParams,
    "recorder": RecorderParams,
    "estimator": EstimatorParams,
    "driver": DriverParams,
    "io_position": IoPositionParams,
    "io_pressure1": IoPressure1Params,
    "io_pressure2": IoPressure2Params,
    "io_valve": IoValveParams,
}


@dataclass(frozen=True)
class AxisConfig:
    """All parameters of one axis; ``AxisConfig()`` is the default (paper scenario, tuned gains)."""

    cylinder: CylinderParams = field(default_factory=CylinderParams)
    gas: GasParams = field(default_factory=GasParams)
    valve: ValveParams = field(default_factory=ValveParams)
    friction: FrictionParams = field(default_factory=FrictionParams)
    model: ModelParams = field(default_factory=ModelParams)
    plant: PlantParams = field(default_factory=PlantParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    pid: PidParams = field(default_factory=PidParams)
    trajectory: TrajectoryParams = field(default_factory=TrajectoryParams)
    simulation: SimulationParams = field(default_factory=SimulationParams)
    simulator: SimulatorParams = field(default_factory=SimulatorParams)
    recorder: RecorderParams = field(default_factory=RecorderParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    driver: DriverParams = field(default_factory=DriverParams)
    io_position: IoPositionParams = field(default_factory=IoPositionParams)
    io_pressure1: IoPressure1Params = field(default_factory=IoPressure1Params)
    io_pressure2: IoPressure2Params = field(default_factory=IoPressure2Params)
    io_valve: IoValveParams = field(default_factory=IoValveParams)

    def replace(self, **dotted: Any) -> "AxisConfig":
        """A copy with ``{"plant.mass_kg": 3.0, ...}`` changed, validated."""
        flat = self.to_flat()
        for key, value in dotted.items():
            if key not in flat:
                raise ConfigError(f"unknown config key '{key}'")
            flat[key] = value
        return from_flat(flat)

    def to_flat(self) -> Dict[str, Any]:
        """``{"section.field": value}`` for every parameter (the ROS parameter names)."""
        out = {}
        for sec in SECTIONS:
            obj = getattr(self, sec)
            for f in dataclasses.fields(obj):
                out[f"{sec}.{f.name}"] = getattr(obj, f.name)
        return out

    def to_params_yaml(self, node: str = "/**") -> str:
        """This configuration as a ROS 2 params file (for ``--params-file``)."""
        return params_yaml(self.to_flat(), node)


def params_yaml(flat: Mapping[str, Any], node: str = "/**") -> str:
    """``{"section.field": value}`` as a ROS 2 params file (``node: ros__parameters: section:
    field: value``), in the given order."""
    import yaml

    nested: Dict[str, Dict[str, Any]] = {}
    for key, value in flat.items():
        sec, name = key.split(".", 1)
        nested.setdefault(sec, {})[name] = value
    return yaml.safe_dump({node: {"ros__parameters": nested}}, sort_keys=False)


def schema() -> Dict[str, dataclasses.Field]:
    """``{"section.field": dataclasses.Field}``: unit, doc and rule in ``field.metadata``."""
    out = {}
    for sec, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            out[f"{sec}.{f.name}"] = f
    return out


_SCHEMA = schema()
#: rule "node_name": ROS node name tokens (letters, digits, '_'; no leading digit), '/'-separated.
_NODE_NAME = re.compile(r"/?(?:[A-Za-z_][A-Za-z0-9_]*/)*[A-Za-z_][A-Za-z0-9_]*")


def _fmt(value: Any) -> str:
    return repr(value)


def coerce(key: str, value: Any) -> Any:
    """Check one ``section.field`` value against the schema; return it with its schema type.

    Raises :class:`ConfigError` naming the key and the value for an unknown key, a wrong type,
    a non-finite number or a value outside the rule.
    """
    f = _SCHEMA.get(key)
    if f is None:
        raise ConfigError(f"unknown config key '{key}'")
    want = type(f.default)
    meta = f.metadata
    if want is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key '{key}' = {_fmt(value)}: must be true or false")
    elif want is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError(f"config key '{key}' = {_fmt(value)}: must be an integer")
    elif want is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(
                f"config key '{key}' = {_fmt(value)}: must be a number ({meta['unit']})"
            )
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"config key '{key}' = {_fmt(value)}: must be finite")
    elif want is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key '{key}' = {_fmt(value)}: must be a string")
    rule = meta.get("check")
    bounds = meta.get("bounds")
    if bounds is not None:
        why = bounds.violation(value, meta.get("unit", ""))
        if why:
            raise ConfigError(f"config key '{key}' = {_fmt(value)}: {why}")
    if rule == "node_name" and not _NODE_NAME.fullmatch(value):
        raise ConfigError(
            f"config key '{key}' = {_fmt(value)}: must be a ROS node name, relative "
            "or absolute (e.g. 'cascade_controller', '/axis2/cascade_controller')"
        )
    choices = meta.get("choices") or ()
    if choices and value not in choices:
        raise ConfigError(
            f"config key '{key}' = {_fmt(value)}: must be one of {', '.join(map(str, choices))}"
        )
    return value


def _cross_checks(cfg: AxisConfig) -> None:
    """Physical consistency between sections (each error names the keys and values)."""
    g, v, fr, c, p, tr, sim = (
        cfg.gas,
        cfg.valve,
        cfg.friction,
        cfg.cylinder,
        cfg.plant,
        cfg.trajectory,
        cfg.simulation,
    )
    if g.supply_pressure_pa <= g.atmosphere_pressure_pa:
        raise ConfigError(
            f"config key 'gas.supply_pressure_pa' = {g.supply_pressure_pa!r}: supply must be above "
            f"the atmosphere 'gas.atmosphere_pressure_pa' = {g.atmosphere_pressure_pa!r}"
        )
    if not v.voltage_min_v < v.null_voltage_v < v.voltage_max_v:
        raise ConfigError(
            f"config key 'valve.null_voltage_v' = {v.null_voltage_v!r}: must lie strictly inside "
            f"(valve.voltage_min_v, valve.voltage_max_v) = ({v.voltage_min_v}, {v.voltage_max_v}) "
            "(the closed mid position of a 5/3 valve lies between its two ends)"
        )
    if v.dead_zone_v >= v.full_opening_v:
        raise ConfigError(
            f"config key 'valve.dead_zone_v' = {v.dead_zone_v!r}: must be below "
            f"valve.full_opening_v = {v.full_opening_v!r}"
        )
    if v.laminar_ratio <= v.critical_ratio:
        raise ConfigError(
            f"config key 'valve.laminar_ratio' = {v.laminar_ratio!r}: must be above "
            f"valve.critical_ratio = {v.critical_ratio!r}"
        )
    if fr.static_n < fr.coulomb_n:
        raise ConfigError(
            f"config key 'friction.static_n' = {fr.static_n!r}: must be >= "
            f"friction.coulomb_n = {fr.coulomb_n!r}"
        )
    if not 0.0 <= p.initial_position_m <= c.stroke_m:
        raise ConfigError(
            f"config key 'plant.initial_position_m' = {p.initial_position_m!r}: must lie "
            f"inside the stroke [0, {c.stroke_m}] m"
        )
    for key in ("initial_pressure_1_pa", "initial_pressure_2_pa"):
        val = getattr(p, key)
        if not g.atmosphere_pressure_pa * 0.5 <= val <= g.supply_pressure_pa * 1.5:
            raise ConfigError(
                f"config key 'plant.{key}' = {val!r}: implausible chamber pressure "
                f"(supply {g.supply_pressure_pa} Pa, atmosphere {g.atmosphere_pressure_pa} Pa)"
            )
    if not v.voltage_min_v <= cfg.controller.safe_voltage_v <= v.voltage_max_v:
        raise ConfigError(
            f"config key 'controller.safe_voltage_v' = {cfg.controller.safe_voltage_v!r}: "
            f"must lie in [{v.voltage_min_v}, {v.voltage_max_v}] V"
        )
    _sampled_loop_checks(cfg)
    _driver_checks(cfg)
    _model_checks(cfg)
    if sim.window_periods < 2.0:
        raise ConfigError(
            f"config key 'simulation.window_periods' = {sim.window_periods!r}: the "
            "steady-state window must span at least two periods"
        )
    if tr.preview_points < tr.publish_every_ticks:
        raise ConfigError(
            f"config key 'trajectory.preview_points' = {tr.preview_points!r}: must be "
            f">= trajectory.publish_every_ticks = {tr.publish_every_ticks!r} (the "
            "reference would have gaps between messages)"
        )
    if tr.margin_m * 2 >= c.stroke_m:
        raise ConfigError(f"config key 'trajectory.margin_m' = {tr.margin_m!r}: leaves no stroke")


def _model_checks(cfg: AxisConfig) -> None:
    """The identified model: a compensation needs the values it compensates with."""
    m, v = cfg.model, cfg.valve
    if m.friction_compensation != "none" and m.coulomb_n <= 0.0:
        raise ConfigError(
            f"config key 'model.friction_compensation' = {m.friction_compensation!r} needs an "
            f"identified friction: model.coulomb_n = {m.coulomb_n!r} (run pneumatic-cascade "
            "identify and load the file it writes)"
        )
    if m.static_n and m.static_n < m.coulomb_n:
        raise ConfigError(
            f"config key 'model.static_n' = {m.static_n!r}: must be >= model.coulomb_n = "
            f"{m.coulomb_n!r} (the break-away force is the larger one)"
        )
    if m.mass_feedforward and m.mass_kg <= 0.0:
        raise ConfigError(
            f"config key 'model.mass_feedforward' = True needs an identified mass: model.mass_kg "
            f"= {m.mass_kg!r} (run pneumatic-cascade identify and load the file it writes)"
        )
    if m.valve_map == "identified":
        if not v.voltage_min_v < m.valve_null_voltage_v < v.voltage_max_v:
            raise ConfigError(
                f"config key 'model.valve_null_voltage_v' = {m.valve_null_voltage_v!r}: must lie "
                f"inside (valve.voltage_min_v, valve.voltage_max_v) = ({v.voltage_min_v}, "
                f"{v.voltage_max_v})"
            )
        if m.valve_dead_zone_v >= v.full_opening_v:
            raise ConfigError(
                f"config key 'model.valve_dead_zone_v' = {m.valve_dead_zone_v!r}: must be below "
                f"valve.full_opening_v = {v.full_opening_v!r}"
            )
        if m.valve_critical_ratio >= v.laminar_ratio:
            raise ConfigError(
                f"config key 'model.valve_critical_ratio' = {m.valve_critical_ratio!r}: must be "
                f"below valve.laminar_ratio = {v.laminar_ratio!r}"
            )


#: Registers per data type of a register map (config sections ``io_*``).
REGISTERS_PER_TYPE = {"int16": 1, "uint16": 1, "int32": 2, "uint32": 2, "float32": 2}
#: Raw range of the integer types.
RAW_RANGE = {
    "int16": (-32768, 32767),
    "uint16": (0, 65535),
    "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1),
}
IO_SIGNALS = ("io_position", "io_pressure1", "io_pressure2", "io_valve")


def io_unit(sec: str) -> str:
    """The unit suffix of a signal section's value fields (``m``, ``pa``, ``v``)."""
    return next(f.name for f in dataclasses.fields(SECTIONS[sec]) if f.name.startswith("min_"))[4:]


def _driver_checks(cfg: AxisConfig) -> None:
    """The valve driver's limits and the register map: points, ranges, no shared register."""
    d, v, c = cfg.driver, cfg.valve, cfg.cylinder
    for key in ("clamp_min_v", "clamp_max_v"):
        val = getattr(d, key)
        if not v.voltage_min_v <= val <= v.voltage_max_v:
            raise ConfigError(
                f"config key 'driver.{key}' = {val!r}: must lie in the valve's input range "
                f"[{v.voltage_min_v}, {v.voltage_max_v}] V"
            )
    if not d.clamp_min_v < v.null_voltage_v < d.clamp_max_v:
        raise ConfigError(
            f"config keys 'driver.clamp_min_v', 'driver.clamp_max_v' = {d.clamp_min_v!r}, "
            f"{d.clamp_max_v!r}: must enclose the null voltage {v.null_voltage_v} V"
        )
    if not 0.0 <= d.soft_limit_min_m < d.soft_limit_max_m <= c.stroke_m:
        raise ConfigError(
            f"config keys 'driver.soft_limit_min_m', 'driver.soft_limit_max_m' = "
            f"{d.soft_limit_min_m!r}, {d.soft_limit_max_m!r}: must satisfy 0 <= min < max <= "
            f"cylinder.stroke_m = {c.stroke_m}"
        )
    used: Dict[Tuple[str, int], str] = {}
    for sec in IO_SIGNALS:
        m = getattr(cfg, sec)
        u = io_unit(sec)
        if m.raw_1 == m.raw_2:
            raise ConfigError(
                f"config keys '{sec}.raw_1', '{sec}.raw_2' = {m.raw_1!r}: the two calibration "
                "points need two different raw values"
            )
        if getattr(m, f"value_1_{u}") == getattr(m, f"value_2_{u}"):
            raise ConfigError(
                f"config keys '{sec}.value_1_{u}', '{sec}.value_2_{u}' = "
                f"{getattr(m, f'value_1_{u}')!r}: the two calibration points need two "
                "different values"
            )
        if not getattr(m, f"min_{u}") < getattr(m, f"max_{u}"):
            raise ConfigError(
                f"config keys '{sec}.min_{u}', '{sec}.max_{u}' = {getattr(m, f'min_{u}')!r}, "
                f"{getattr(m, f'max_{u}')!r}: min must be below max"
            )
        lim = RAW_RANGE.get(m.data_type)
        if lim is not None:
            for key in ("raw_1", "raw_2"):
                val = getattr(m, key)
                if not lim[0] <= val <= lim[1]:
                    raise ConfigError(
                        f"config key '{sec}.{key}' = {val!r}: outside the range of "
                        f"{sec}.data_type = {m.data_type!r} [{lim[0]}, {lim[1]}]"
                    )
        if sec == "io_valve" and m.table != "holding":
            raise ConfigError(
                f"config key 'io_valve.table' = {m.table!r}: an output must be a holding register"
            )
        table = "holding" if d.read_write_multiple else m.table
        if d.read_write_multiple and sec != "io_valve" and m.table != "holding":
            raise ConfigError(
                f"config key '{sec}.table' = {m.table!r}: driver.read_write_multiple = true "
                "reads holding registers (function 23); set it to holding or turn function 23 off"
            )
        n = REGISTERS_PER_TYPE[m.data_type]
        if m.address + n > 65536:
            raise ConfigError(
                f"config key '{sec}.address' = {m.address!r}: a {m.data_type} needs {n} "
                "registers, past the last register 65535"
            )
        for r in range(m.address, m.address + n):
            other = used.get((table, r))
            if other is not None:
                raise ConfigError(
                    f"config key '{sec}.address' = {m.address!r}: {table} register {r} is "
                    f"also {other}.address (address collision)"
                )
            used[(table, r)] = sec


def _sampled_loop_checks(cfg: AxisConfig) -> None:
    """Gains and time constants against the control period T_s = 1/controller.control_rate_hz."""
    k = cfg.controller
    ts = 1.0 / k.control_rate_hz
    rate = f"controller.control_rate_hz = {k.control_rate_hz!r}"
    ratio = k.kd_n_s_per_m * ts / k.mass_estimate_kg
    if ratio > KD_TS_PER_MASS_MAX:
        raise ConfigError(
            f"config key 'controller.kd_n_s_per_m' = {k.kd_n_s_per_m!r}: K_D·T_s/M̂ = {ratio:.4g} "
            f"with {rate}, controller.mass_estimate_kg = {k.mass_estimate_kg!r}; must be <= "
            f"{KD_TS_PER_MASS_MAX:g} (beyond it the law's mechanical pole K_D/M̂ lies more than two "
            "decades above the sample rate)"
        )
    if k.lambda_per_s * ts > LAMBDA_TS_MAX:
        raise ConfigError(
            f"config key 'controller.lambda_per_s' = {k.lambda_per_s!r}: λ·T_s = "
            f"{k.lambda_per_s * ts:.4g} with {rate}; must be <= {LAMBDA_TS_MAX:g} (the sliding "
            "surface's error pole no faster than the sample rate)"
        )
    if k.kp_pressure_per_s * ts > KP_PRESSURE_TS_MAX:
        raise ConfigError(
            f"config key 'controller.kp_pressure_per_s' = {k.kp_pressure_per_s!r}: kp·T_s = "
            f"{k.kp_pressure_per_s * ts:.4g} with {rate}; must be <= {KP_PRESSURE_TS_MAX:g} "
            "(beyond it the sampled pressure loop, an integrator under ZOH, is unstable)"
        )
    q_ts = (k.kp_pressure_per_s + k.reaching_rate_per_s) * ts
    if q_ts > KP_PRESSURE_TS_MAX:
        raise ConfigError(
            f"config key 'controller.reaching_rate_per_s' = {k.reaching_rate_per_s!r}: "
            f"(kp + q)·T_s = {q_ts:.4g} with {rate}, controller.kp_pressure_per_s = "
            f"{k.kp_pressure_per_s!r}; must be <= {KP_PRESSURE_TS_MAX:g} (beyond it the sampled "
            "pressure loop outside the boundary layer is unstable)"
        )
    for key, val in (
        ("controller.sensor_timeout_s", k.sensor_timeout_s),
        ("controller.reference_timeout_s", k.reference_timeout_s),
        ("simulator.command_timeout_s", cfg.simulator.command_timeout_s),
    ):
        if val < ts:
            raise ConfigError(
                f"config key '{key}' = {val!r}: must be >= one control period T_s = {ts:g} s "
                f"({rate}; a shorter timeout trips between two samples)"
            )


def from_flat(flat: Mapping[str, Any]) -> AxisConfig:
    """Build and validate an :class:`AxisConfig` from ``{"section.field": value}`` (missing:
    the default)."""
    per_section: Dict[str, Dict[str, Any]] = {s: {} for s in SECTIONS}
    for key, value in flat.items():
        value = coerce(key, value)
        sec, name = key.split(".", 1)
        per_section[sec][name] = value
    cfg = AxisConfig(**{s: SECTIONS[s](**kw) for s, kw in per_section.items()})
    _cross_checks(cfg)
    return cfg


def _flatten(prefix: str, tree: Any, out: Dict[str, Any], where: str) -> None:
    if isinstance(tree, Mapping):
        for k, v in tree.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out, where)
    else:
        if tree is None:
            raise ConfigError(f"config key '{prefix}' has no value ({where})")
        out[prefix] = tree


def _yaml_loader():
    """A safe YAML loader that reads ``7.0e5`` and ``1e6`` as floats (YAML 1.2, and what ROS 2's
    rcl_yaml_param_parser does); PyYAML's YAML 1.1 rules would read them as strings."""
    import re

    import yaml

    class Loader(yaml.SafeLoader):
        pass

    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(
            r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""",
            re.X,
        ),
        list("-+0123456789."),
    )
    return Loader


def yaml_load(text: str):
    """Parse YAML text with ROS 2 number rules (see :func:`_yaml_loader`)."""
    import yaml

    return yaml.load(text, Loader=_yaml_loader())  # noqa: S506 - SafeLoader subclass


def read_params_file(path: str | Path) -> Dict[str, Any]:
    """Read a ROS 2 params YAML file into ``{"section.field": value}``.

    Every top-level node entry (``/**``, ``cascade_controller``, ``/axis/plant_simulator`` ...) is
    merged in file order; each must hold ``ros__parameters``. Keys are validated by the caller.
    """
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read config file '{path}': {exc.strerror}") from None
    try:
        data = yaml_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file '{path}' is not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(
            f"config file '{path}': expected a mapping of node names to ros__parameters"
        )
    flat: Dict[str, Any] = {}
    for node, body in data.items():
        if not isinstance(body, Mapping) or "ros__parameters" not in body:
            raise ConfigError(
                f"config file '{path}': entry '{node}' has no 'ros__parameters' mapping"
            )
        extra = set(body) - {"ros__parameters"}
        if extra:
            raise ConfigError(
                f"config file '{path}': entry '{node}' has unknown key(s) {sorted(extra)}"
            )
        params = body["ros__parameters"]
        if not isinstance(params, Mapping):
            raise ConfigError(f"config file '{path}': '{node}.ros__parameters' must be a mapping")
        _flatten("", params, flat, str(path))
    for key in flat:
        if key not in _SCHEMA and not key.startswith(NODE_ONLY_PREFIXES):
            raise ConfigError(f"unknown config key '{key}' in '{path}'")
    return flat


#: ROS-side parameters every node may carry that are not part of the axis schema (ignored offline).
NODE_ONLY_PREFIXES: Tuple[str, ...] = (
    "use_sim_time",
    "qos_overrides",
    "start_type_description_service",
)


def parse_override(text: str) -> Tuple[str, Any]:
    """``"plant.mass_kg=3"`` -> ``("plant.mass_kg", 3)`` (YAML scalar syntax for the value)."""
    import yaml

    if "=" not in text:
        raise ConfigError(f"override '{text}' must look like section.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = yaml_load(raw)
    except yaml.YAMLError:
        value = raw
    return key, value


def load_config(
    paths: Sequence[str | Path] = (), overrides: Mapping[str, Any] | Iterable[str] = ()
) -> AxisConfig:
    """Defaults, then each params file in order, then ``overrides``; validated.

    ``overrides`` is a mapping ``{"plant.mass_kg": 3.0}`` or strings ``"plant.mass_kg=3"``.
    """
    flat: Dict[str, Any] = {}
    for p in paths:
        flat.update({k: v for k, v in read_params_file(p).items() if k in _SCHEMA})
    if isinstance(overrides, Mapping):
        items = list(overrides.items())
    else:
        items = [parse_override(o) for o in overrides]
    for key, value in items:
        if key not in _SCHEMA:
            raise ConfigError(f"unknown config key '{key}'")
        flat[key] = value
    return from_flat(flat)


def config_dir() -> Path:
    """The package's ``config/`` folder: the source tree's, else the installed share dir."""
    src = Path(__file__).resolve().parents[2] / "config"
    if src.is_dir():
        return src
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("pneumatic_cascade")) / "config"
    except Exception:  # noqa: BLE001 - any lookup failure means: not installed
        return src


#: The register map of the valve driver and the emulator when none is named (config/).
DEFAULT_MAP = "io_generic16.yaml"

#: The files that describe the default axis, in load order.
DEFAULT_FILES = ("axis.yaml", "controller.yaml", "trajectory.yaml")


#: The files the ROS system loads (``pneumatic-cascade up``, launch/axis.launch.py): the default
# axis
#: plus the latency-tolerant gains, because over DDS a sample's command reaches the valve a tick
# late
#: often enough to destabilise the zero-delay tuning (config/controller_robust.yaml explains).
ROS_FILES = ("axis.yaml", "controller.yaml", "controller_robust.yaml", "trajectory.yaml")


def default_paths() -> Tuple[Path, ...]:
    """The offline default: :data:`DEFAULT_FILES` in the package's config folder."""
    d = config_dir()
    return tuple(d / n for n in DEFAULT_FILES)


def ros_default_paths() -> Tuple[Path, ...]:
    """The ROS system's default: :data:`ROS_FILES` in the package's config folder."""
    d = config_dir()
    return tuple(d / n for n in ROS_FILES)
