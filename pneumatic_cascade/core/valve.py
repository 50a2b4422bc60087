"""5/3 proportional valve: ISO 6358 mass flow per metering edge, and the inversion û -> U.

Conventions (docs/MODEL.md):

* ``U`` is the absolute valve voltage [V]; ``u = polarity·(U - U0)`` the centred command.
  ``u > 0`` connects supply -> chamber 1 and chamber 2 -> exhaust.
* The spool *opening* ``o ∈ [-1, 1]`` is the signed fraction of the full metering area:
  ``o = sgn(u)·clip((|u| - u_dz)/(u_full - u_dz), 0, 1)`` (dead zone, then linear, then saturated).
* ``q_m1`` is the mass flow INTO chamber 1, ``q_m2`` the mass flow OUT OF chamber 2 [kg/s]; both
  are positive for ``u > 0`` and both raise pΔ = p1 - p2.

Flow through one edge (ISO 6358, docs/MODEL.md §3.2), upstream ``p_u``, downstream ``p_d``,
``x = p_d/p_u``::

    q = C·ρ0·p_u·sqrt(T0/T_u)·φ(x)
    φ = 1                                   x ≤ b            (choked)
    φ = sqrt(1 - ((x - b)/(1 - b))²)        b < x ≤ β_lam    (subsonic)
    φ = φ(β_lam)·(1 - x)/(1 - β_lam)        β_lam < x ≤ 1    (laminar regularisation)

Reverse flow through an edge (``p_d > p_u``) is allowed and negative. Every edge's upstream gas is
at the supply temperature ``T`` (adiabatic chambers at supply temperature, as in the paper).

Everything here is called per integrator stage or per control tick: plain floats, no allocation
beyond returned tuples, no numpy.
"""

from __future__ import annotations

import math

from .config import AxisConfig


class ValveModel:
    """Static flow map of the valve (the same model serves the plant and the controller's
    inversion).

    Parameters come from ``cfg.valve`` and ``cfg.gas``. All methods take SI values.
    """

    __slots__ = (
        "c_rho",
        "b",
        "beta",
        "phi_beta",
        "lam_slope",
        "one_minus_b",
        "p_s",
        "p_atm",
        "u0",
        "u_min",
        "u_max",
        "u_full",
        "u_dz",
        "polarity",
        "rRT",
    )

    def __init__(self, cfg: AxisConfig):
        v, g = cfg.valve, cfg.gas
        #: C·ρ0·sqrt(T0/T) [kg/(s·Pa)] at full opening
        self.c_rho = (
            v.sonic_conductance_m3_per_s_pa
            * v.reference_density_kg_m3
            * math.sqrt(v.reference_temperature_k / g.temperature_k)
        )
        self.b = v.critical_ratio
        self.beta = v.laminar_ratio
        self.one_minus_b = 1.0 - self.b
        r = (self.beta - self.b) / self.one_minus_b
        self.phi_beta = math.sqrt(1.0 - r * r)
        self.lam_slope = self.phi_beta / (1.0 - self.beta)
        self.p_s = g.supply_pressure_pa
        self.p_atm = g.atmosphere_pressure_pa
        self.u0 = v.null_voltage_v
        self.u_min = v.voltage_min_v
        self.u_max = v.voltage_max_v
        self.u_full = v.full_opening_v
        self.u_dz = v.dead_zone_v
        self.polarity = float(v.polarity)
        #: r·R·T [J/kg]
        self.rRT = g.heat_ratio * g.gas_constant_j_per_kg_k * g.temperature_k

    # ----------------------------------------------------------------- flow
    def phi(self, x: float) -> float:
        """ISO 6358 flow function φ(x) for the pressure ratio x = p_d/p_u ∈ [0, 1]."""
        if x <= self.b:
            return 1.0
        if x <= self.beta:
            r = (x - self.b) / self.one_minus_b
            return math.sqrt(1.0 - r * r)
        if x >= 1.0:
            return 0.0
        return self.lam_slope * (1.0 - x)

    def edge_flow(self, p_u: float, p_d: float) -> float:
        """Mass flow [kg/s] through one fully open edge from ``p_u`` to ``p_d`` [Pa] (negative
        if reversed)."""
        if p_u >= p_d:
            return self.c_rho * p_u * self.phi(p_d / p_u)
        return -self.c_rho * p_d * self.phi(p_u / p_d)

    def flows(self, opening: float, p1: float, p2: float):
        """``(q_m1, q_m2)`` [kg/s] for spool opening ``o ∈ [-1, 1]`` (paper eqs. 4-5)."""
        if opening > 0.0:
            return (
                opening * self.edge_flow(self.p_s, p1),
                opening * self.edge_flow(p2, self.p_atm),
            )
        if opening < 0.0:
            # chamber 1 exhausts (flow into 1 is negative), chamber 2 fills (flow out of 2 negative)
            return (
                opening * self.edge_flow(p1, self.p_atm),
                opening * self.edge_flow(self.p_s, p2),
            )
        return (0.0, 0.0)

    # -------------------------------------------------------------- voltage
    def opening(self, voltage: float) -> float:
        """Static spool opening ``o ∈ [-1, 1]`` for the absolute valve voltage U [V]."""
        if voltage > self.u_max:
            voltage = self.u_max
        elif voltage < self.u_min:
            voltage = self.u_min
        u = self.polarity * (voltage - self.u0)
        mag = (abs(u) - self.u_dz) / (self.u_full - self.u_dz)
        if mag <= 0.0:
            return 0.0
        if mag > 1.0:
            mag = 1.0
        return mag if u > 0.0 else -mag

    def voltage(self, opening: float):
        """Inverse of :meth:`opening` with dead-zone inverse: ``(U [V], saturated)``.

        ``opening`` outside [-1, 1] saturates; so does a voltage outside [U_min, U_max].
        """
        sat = False
        if opening > 1.0:
            opening, sat = 1.0, True
        elif opening < -1.0:
            opening, sat = -1.0, True
        if opening == 0.0:
            u = 0.0
        else:
            mag = self.u_dz + abs(opening) * (self.u_full - self.u_dz)
            u = mag if opening > 0.0 else -mag
        voltage = self.u0 + self.polarity * u
        if voltage > self.u_max:
            voltage, sat = self.u_max, True
        elif voltage < self.u_min:
            voltage, sat = self.u_min, True
        return voltage, sat

    # ------------------------------------------------------------ inversion
    def u_hat_gain(self, positive: bool, p1: float, p2: float, v1: float, v2: float) -> float:
        """G± [Pa/s per unit opening] of docs/MODEL.md §3.4: û = G±·o on the chosen half axis.

        ``positive``: G₊ = rRT·[q(p_s→p1)/V1 + q(p2→p_atm)/V2];
        else          G₋ = rRT·[q(p1→p_atm)/V1 + q(p_s→p2)/V2] (magnitudes).
        """
        if positive:
            return self.rRT * (
                self.edge_flow(self.p_s, p1) / v1 + self.edge_flow(p2, self.p_atm) / v2
            )
        return self.rRT * (self.edge_flow(p1, self.p_atm) / v1 + self.edge_flow(self.p_s, p2) / v2)

    def invert(self, u_hat: float, p1: float, p2: float, v1: float, v2: float, g_min: float):
        """Voltage realising the command-dependent pressure rate û [Pa/s] (paper eq. 9 inverted).

        Branch on sgn(û) (= sgn(u) while p_atm < p_i < p_s), divide by G± guarded by ``g_min``,
        then invert the opening map with dead-zone inverse and saturation. Returns
        ``(U [V], opening (unsaturated, signed), saturated)``.
        """
        if u_hat >= 0.0:
            g = self.u_hat_gain(True, p1, p2, v1, v2)
            if g < g_min:
                g = g_min
            o = u_hat / g
        else:
            g = self.u_hat_gain(False, p1, p2, v1, v2)
            if g < g_min:
                g = g_min
            o = u_hat / g
        voltage, sat = self.voltage(o)
        return voltage, o, sat

    def u_hat(self, opening: float, p1: float, p2: float, v1: float, v2: float) -> float:
        """Forward map (paper eq. 9): û = rRT·[q_m1/V1 + q_m2/V2] [Pa/s] for an opening."""
        q1, q2 = self.flows(opening, p1, p2)
        return self.rRT * (q1 / v1 + q2 / v2)
