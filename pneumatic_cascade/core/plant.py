"""The servo-pneumatic axis: chamber pressures, piston, LuGre friction, end stops, valve.

State ``(p1, p2, y, v, z)`` plus, with ``valve.spool_dynamics``, the spool opening and its rate.
Equations (paper numbering; docs/MODEL.md):

* (2) ``dp1/dt = (-r·A·v·p1 + r·R·T·q_m1)/V1``,  ``V1 = V10 + A·y``
* (3) ``dp2/dt = (+r·A·v·p2 - r·R·T·q_m2)/V2``,  ``V2 = V20 + A·(L - y)``
* (6) ``M·dv/dt = A·(p1 - p2) - F_friction + F_ext + F_stop``
* LuGre bristle state ``z`` (:mod:`pneumatic_cascade.core.friction`), valve flows
(:mod:`pneumatic_cascade.core.valve`).
* End stops: one-sided spring-damper at y = 0 and y = L (pushes only, never pulls).

Integration (:meth:`PneumaticAxis.step`): the valve voltage is held over the step (ZOH); the step is
split into ``n`` equal sub-steps, each a Strang splitting: half a step of the *exact* bristle
update at
frozen velocity, one classical RK4 step of the other states with ``z`` frozen, another half step of
``z``. ``n`` adapts to the stiffness actually present (the laminar pressure mode, fastest near the
end
caps, ≈0.2·|o|/V s⁻¹; the bristle/end-stop spring sqrt(k/M)); see :meth:`substeps`. The monolithic
right-hand side :meth:`rhs` serves the scipy reference solutions (tests and benchmark).
"""

from __future__ import annotations

import math
from math import exp, sqrt

from .config import AxisConfig
from .friction import LuGre
from .valve import ValveModel


class PneumaticAxis:
    """Simulated plant. Attributes ``p1, p2`` [Pa abs], ``y`` [m], ``v`` [m/s], ``z`` [m], ``t``
    [s],
    ``a`` [m/s²] (acceleration at the end of the last step, the "measured" acceleration)."""

    def __init__(self, cfg: AxisConfig):
        self.cfg = cfg
        c, g, p = cfg.cylinder, cfg.gas, cfg.plant
        self.valve = ValveModel(cfg)
        self.friction = LuGre(cfg.friction)
        self.A = c.area_m2
        self.L = c.stroke_m
        self.V10 = c.dead_volume_1_m3
        self.V20 = c.dead_volume_2_m3
        self.r = g.heat_ratio
        self.rRT = g.heat_ratio * g.gas_constant_j_per_kg_k * g.temperature_k
        self.k_stop = p.end_stop_stiffness_n_per_m
        self.c_stop = p.end_stop_damping_n_s_per_m
        self.max_substep = p.max_substep_s
        vp = cfg.valve
        self.spool = vp.spool_dynamics
        self.wn = 2.0 * math.pi * vp.spool_bandwidth_hz
        self.zeta = vp.spool_damping
        # laminar-branch slope bound: d(q/o)/dp <= c_rho·φ(β)/(1-β)  [kg/(s·Pa)]
        self._lam_rate = self.rRT * self.valve.c_rho * self.valve.lam_slope
        # flat copies for the inlined right-hand side
        va = self.valve
        self._b, self._beta, self._omb, self._lam = va.b, va.beta, va.one_minus_b, va.lam_slope
        self._p_s, self._p_atm = va.p_s, va.p_atm
        self._rRT_c = self.rRT * va.c_rho
        fr = self.friction
        self._fr_on = fr.enabled
        self._fc, self._fs_fc, self._inv_vs2 = fr.fc, fr.fs_fc, fr.inv_vs2
        self._s0, self._s1, self._s2 = fr.sigma0, fr.sigma1, fr.sigma2
        self._v1_floor, self._v2_floor = 0.01 * self.V10, 0.01 * self.V20
        self.mass = p.mass_kg
        self.external_force = p.external_force_n
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, y=None, v=None, p1=None, p2=None, z=None):
        p = self.cfg.plant
        self.t = 0.0
        self.y = p.initial_position_m if y is None else y
        self.v = p.initial_velocity_m_s if v is None else v
        self.p1 = p.initial_pressure_1_pa if p1 is None else p1
        self.p2 = p.initial_pressure_2_pa if p2 is None else p2
        self.z = self.friction.steady_state_z(self.v) if z is None else z
        self.o = 0.0
        self.od = 0.0
        self.a = 0.0
        self.voltage = self.valve.u0
        self._set_mech_substeps()
        self.a = self._accel(self.p1, self.p2, self.y, self.v, self.z)

    def set_mass(self, mass_kg: float) -> None:
        """Change the moving mass M [kg] (payload change at run time)."""
        if not (mass_kg > 0.0 and math.isfinite(mass_kg)):
            raise ValueError(f"plant.mass_kg = {mass_kg!r}: must be a finite number > 0")
        self.mass = mass_kg
        self._set_mech_substeps()

    def set_external_force(self, force_n: float) -> None:
        """External force on the piston [N], positive along +y."""
        if not math.isfinite(force_n):
            raise ValueError(f"plant.external_force_n = {force_n!r}: must be finite")
        self.external_force = force_n

    def _set_mech_substeps(self):
        """Frequencies of the stiff mechanical modes for :meth:`substeps`: the presliding spring
        sqrt(σ0/M) everywhere, the end-stop spring sqrt(k_stop/M) within 1 mm of an end stop."""
        fr = self.friction
        s0 = fr.sigma0 if fr.enabled else 0.0
        self._w_fric = math.sqrt(s0 / self.mass)
        self._c_fric = (fr.sigma1 + fr.sigma2) / self.mass if fr.enabled else 0.0
        self._w_stop = math.sqrt((s0 + self.k_stop) / self.mass)
        self._c_stop_rate = (self._c_fric * self.mass + self.c_stop) / self.mass
        self._stop_zone = 1e-3

    def volumes(self, y: float):
        """(V1, V2) [m³] at position y, floored at 1 % of the dead volume (end-stop penetration)."""
        v1 = self.V10 + self.A * y
        v2 = self.V20 + self.A * (self.L - y)
        if v1 < 0.01 * self.V10:
            v1 = 0.01 * self.V10
        if v2 < 0.01 * self.V20:
            v2 = 0.01 * self.V20
        return v1, v2

    @property
    def pneumatic_force(self) -> float:
        """A·(p1 - p2) [N]."""
        return self.A * (self.p1 - self.p2)

    # ------------------------------------------------------------ dynamics
    def _stop_force(self, y: float, v: float) -> float:
        if y < 0.0:
            f = -self.k_stop * y - self.c_stop * v
            return f if f > 0.0 else 0.0
        if y > self.L:
            f = -self.k_stop * (y - self.L) - self.c_stop * v
            return f if f < 0.0 else 0.0
        return 0.0

    def _accel(self, p1, p2, y, v, z):
        return (
            self.A * (p1 - p2)
            - self.friction.force(v, z)
            + self.external_force
            + self._stop_force(y, v)
        ) / self.mass

    def _deriv(self, p1, p2, y, v, z, o):
        """Derivatives of (p1, p2, y, v) for a given spool opening, z frozen (eqs. 2, 3, 6).

        The ISO 6358 edge flows of :class:`~pneumatic_cascade.core.valve.ValveModel` are inlined
        here
        (this runs 4x per sub-step); ``test_plant`` checks it against ``ValveModel.flows``.
        """
        A = self.A
        v1 = self.V10 + A * y
        v2 = self.V20 + A * (self.L - y)
        if v1 < self._v1_floor:
            v1 = self._v1_floor
        if v2 < self._v2_floor:
            v2 = self._v2_floor
        if o != 0.0:
            b, beta, omb, lam = self._b, self._beta, self._omb, self._lam
            if o > 0.0:
                pu1, pd1, pu2, pd2 = self._p_s, p1, p2, self._p_atm
            else:
                pu1, pd1, pu2, pd2 = p1, self._p_atm, self._p_s, p2
            # edge 1 (supply -> 1, or 1 -> atmosphere), reverse flow negative
            if pu1 >= pd1:
                sgn1, x = 1.0, pd1 / pu1
            else:
                sgn1, x, pu1 = -1.0, pu1 / pd1, pd1
            if x <= b:
                f1 = 1.0
            elif x <= beta:
                rr = (x - b) / omb
                f1 = sqrt(1.0 - rr * rr)
            else:
                f1 = lam * (1.0 - x)
            # edge 2 (2 -> atmosphere, or supply -> 2)
            if pu2 >= pd2:
                sgn2, x = 1.0, pd2 / pu2
            else:
                sgn2, x, pu2 = -1.0, pu2 / pd2, pd2
            if x <= b:
                f2 = 1.0
            elif x <= beta:
                rr = (x - b) / omb
                f2 = sqrt(1.0 - rr * rr)
            else:
                f2 = lam * (1.0 - x)
            k = self._rRT_c * o
            w1 = k * sgn1 * pu1 * f1  # rRT * q_m1
            w2 = k * sgn2 * pu2 * f2  # rRT * q_m2
        else:
            w1 = w2 = 0.0
        rav = self.r * A * v
        dp1 = (w1 - rav * p1) / v1
        dp2 = (rav * p2 - w2) / v2
        if self._fr_on:
            gv = self._fc + self._fs_fc * exp(-v * v * self._inv_vs2)
            zd = v - self._s0 * (v if v > 0.0 else -v) * z / gv
            f = A * (p1 - p2) - (self._s0 * z + self._s1 * zd + self._s2 * v) + self.external_force
        else:
            f = A * (p1 - p2) + self.external_force
        if y < 0.0 or y > self.L:
            f += self._stop_force(y, v)
        return dp1, dp2, v, f / self.mass

    def substeps(self, dt: float) -> int:
        """Sub-steps for a hold interval ``dt`` so that every explicit mode has h·|λ| ≤ 2."""
        n = int(math.ceil(dt / self.max_substep - 1e-9))
        o = abs(self.o) if self.spool else abs(self.valve.opening(self.voltage))
        if o > 0.0:
            v1, v2 = self.volumes(self.y)
            lam = self._lam_rate * o / (v1 if v1 < v2 else v2)
            n = max(n, int(math.ceil(dt * lam / 2.0)))
        w, c = self._w_fric, self._c_fric
        zone = self._stop_zone + 2.0 * abs(self.v) * dt  # contact possible within this step
        if self.y < zone or self.y > self.L - zone:
            w, c = self._w_stop, self._c_stop_rate
        n = max(n, int(math.ceil(dt * w / 1.0)), int(math.ceil(dt * c / 2.0)))
        if self.spool:
            n = max(n, int(math.ceil(dt * self.wn / 1.0)))
        return n if n > 0 else 1

    def step(self, voltage: float, dt: float) -> None:
        """Advance the plant by ``dt`` [s] holding the valve voltage ``voltage`` [V] (ZOH)."""
        if not math.isfinite(voltage):
            voltage = self.valve.u0
        self.voltage = voltage
        o_cmd = self.valve.opening(voltage)
        if not self.spool:
            self.o = o_cmd
        n = self.substeps(dt)
        h = dt / n
        hh = 0.5 * h
        fr = self.friction
        deriv = self._deriv
        p1, p2, y, v, z = self.p1, self.p2, self.y, self.v, self.z
        o, od = self.o, self.od
        wn2 = self.wn * self.wn
        c_sp = 2.0 * self.zeta * self.wn
        spool = self.spool
        advance_z = fr.advance_z
        for _ in range(n):
            z = advance_z(z, v, hh)
            if spool:
                # spool: o'' = wn²(o_cmd - o) - 2ζwn o'  (RK4 together with the rest)
                k1 = deriv(p1, p2, y, v, z, o)
                ka = od
                kb = wn2 * (o_cmd - o) - c_sp * od
                o2, od2 = o + hh * ka, od + hh * kb
                k2 = deriv(p1 + hh * k1[0], p2 + hh * k1[1], y + hh * k1[2], v + hh * k1[3], z, o2)
                ka2, kb2 = od2, wn2 * (o_cmd - o2) - c_sp * od2
                o3, od3 = o + hh * ka2, od + hh * kb2
                k3 = deriv(p1 + hh * k2[0], p2 + hh * k2[1], y + hh * k2[2], v + hh * k2[3], z, o3)
                ka3, kb3 = od3, wn2 * (o_cmd - o3) - c_sp * od3
                o4, od4 = o + h * ka3, od + h * kb3
                k4 = deriv(p1 + h * k3[0], p2 + h * k3[1], y + h * k3[2], v + h * k3[3], z, o4)
                ka4, kb4 = od4, wn2 * (o_cmd - o4) - c_sp * od4
                o += h / 6.0 * (ka + 2.0 * ka2 + 2.0 * ka3 + ka4)
                od += h / 6.0 * (kb + 2.0 * kb2 + 2.0 * kb3 + kb4)
                if o > 1.0:
                    o, od = 1.0, 0.0
                elif o < -1.0:
                    o, od = -1.0, 0.0
            else:
                # classical RK4 on (p1, p2, y, v); the y-derivative of a stage is its velocity
                a1, b1, _, c1 = deriv(p1, p2, y, v, z, o)
                v2 = v + hh * c1
                a2, b2, _, c2 = deriv(p1 + hh * a1, p2 + hh * b1, y + hh * v, v2, z, o)
                v3 = v + hh * c2
                a3, b3, _, c3 = deriv(p1 + hh * a2, p2 + hh * b2, y + hh * v2, v3, z, o)
                v4 = v + h * c3
                a4, b4, _, c4 = deriv(p1 + h * a3, p2 + h * b3, y + h * v3, v4, z, o)
                h6 = h / 6.0
                p1 += h6 * (a1 + 2.0 * (a2 + a3) + a4)
                p2 += h6 * (b1 + 2.0 * (b2 + b3) + b4)
                y += h6 * (v + 2.0 * (v2 + v3) + v4)
                v += h6 * (c1 + 2.0 * (c2 + c3) + c4)
                z = advance_z(z, v, hh)
                continue
            h6 = h / 6.0
            p1 += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            p2 += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            y += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            v += h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
            z = advance_z(z, v, hh)
        self.p1, self.p2, self.y, self.v, self.z = p1, p2, y, v, z
        self.o, self.od = o, od
        self.t += dt
        self.a = deriv(p1, p2, y, v, z, o)[3]

    # ---------------------------------------------------- reference model
    def rhs(self, t, x, voltage):
        """Monolithic right-hand side for scipy: x = [p1, p2, y, v, z] (no spool dynamics).

        Same equations as :meth:`step`, with dz/dt = v - σ0|v|z/g(v) as an ordinary state.
        """
        p1, p2, y, v, z = x[0], x[1], x[2], x[3], x[4]
        o = self.valve.opening(voltage)
        dp1, dp2, dy, dv = self._deriv(p1, p2, y, v, z, o)
        zd = self.friction.z_dot(v, z) if self.friction.enabled else 0.0
        return [dp1, dp2, dy, dv, zd]

    def state(self):
        """(p1, p2, y, v, z)."""
        return (self.p1, self.p2, self.y, self.v, self.z)


def hold_interval(step, u: float, stamp: int, a_ns: int, b_ns: int, pend):
    """Advance a plant over ``[a_ns, b_ns]`` (steady time [ns]) under a *causal* zero-order hold.

    ``step(U, dt)`` is the plant's :meth:`PneumaticAxis.step`; ``u`` [V] is the voltage in force
    at ``a_ns`` and ``stamp`` the sensor stamp it was computed from. ``pend`` is a deque of
    ``(t_ns, U, stamp)`` commands, oldest first, ``t_ns`` the time each reached the valve. Every
    command with ``t_ns < b_ns`` is popped and acts from ``max(t_ns, a_ns)``: the interval is split
    there, so a command never acts before it arrived (one received before ``a_ns`` acts from
    ``a_ns``); later ones stay queued for the next interval. Returns ``(U, stamp)`` in force at
    ``b_ns``.

    This is the valve side of the loop delay: the offline loop models the same hold with a fixed
    delay (``simulation.command_delay_s``, :func:`pneumatic_cascade.core.simulation.simulate`).
    """
    a = a_ns
    while pend and pend[0][0] < b_ns:
        tc, uc, sc = pend.popleft()
        if tc > a:
            step(u, (tc - a) * 1e-9)
            a = tc
        u, stamp = uc, sc
    if b_ns > a:
        step(u, (b_ns - a) * 1e-9)
    return u, stamp


def latch(u: float, stamp: int, a_ns: int, pend):
    """The command a *synchronous* output latches at the sample instant ``a_ns`` (steady time
    [ns]): the newest of ``pend`` (as :func:`hold_interval`) received at or before ``a_ns``, held
    over the whole next period; later ones stay queued. Returns ``(U, stamp)``."""
    while pend and pend[0][0] <= a_ns:
        _tc, u, stamp = pend.popleft()
    return u, stamp
