"""The variable-structure cascade controller (paper eqs. 12-21) and the valve-map inversion.

Per sample (docs/MODEL.md), with ỹ = y - y_d (measured minus desired):

1. ``s = dỹ + λ·ỹ``, ``ÿ_r = ÿ_d - λ·dỹ``                                    (17)
2. ``g_d = M̂·ÿ_r - K_D·s``, ``pΔd = g_d/A``                                (16), (12)
3. ``dpΔd/dt = [M̂·(y⃛_d - λ·ddỹ) - K_D·(ddỹ + λ·dỹ)]/A`` (needs ÿ: see ``acceleration_source``)
4. ``p̃Δ = (p1 - p2) - pΔd``                                                 (12)
5. ``ĥ = -r·A·ẏ·(p1/V1 + p2/V2)``                                           (10)
6. ``û = dpΔd/dt - ĥ - k·sat(p̃Δ/Φ) - kp·p̃Δ - q·dz(p̃Δ) - A·s``              (21)
   with ``dz(x) = x - Φ·sat(x/Φ)``, zero inside the boundary layer (§5.1)
7. ``U = U0 + inverse valve map(û)`` with dead-zone inverse and saturation    (9), §3.4

The mass estimate ``M̂`` (0.3 kg in the paper) does not follow the plant, and the law knows nothing
of friction. ``Φ = 0`` gives the paper's ``sgn``. The ``-A·s`` term has the units m³/s in SI while
the rest of (21) is Pa/s; it is kept as the paper writes it (``coupling_term``) and is numerically
negligible (< 1e-3 Pa/s against k = 5e6 Pa/s), see docs/MODEL.md §8.3.

Sampling: the law is evaluated once per sample and the voltage held (ZOH) until the next one.
Everything per tick is plain floats; :meth:`CascadeController.update` allocates nothing but floats.
"""

from __future__ import annotations

import math
from typing import Optional

from .config import AxisConfig
from .valve import ValveModel

#: Names of the internal signals, in the order of :meth:`CascadeController.signals`.
SIGNAL_NAMES = (
    "y_err_m",  # ỹ = y - y_d
    "v_err_m_s",  # dỹ
    "s_m_s",  # sliding variable s
    "g_d_n",  # desired force
    "p_delta_d_pa",  # desired pressure difference
    "p_delta_dot_d_pa_s",
    "p_delta_err_pa",  # p̃Δ
    "h_hat_pa_s",  # ĥ
    "u_hat_pa_s",  # û
    "accel_used_m_s2",  # acceleration used in dpΔd/dt
    "opening",  # requested spool opening (unsaturated)
    "voltage_v",  # commanded U
    "saturated",  # 1.0 if the valve saturated this tick
    "prediction_s",  # τ the state was predicted over (DelayCompensator; 0 without)
)


def model_config(cfg: AxisConfig) -> AxisConfig:
    """``cfg`` with the valve section the law inverts: the identified map of the ``model``
    section (``model.valve_map = identified``), else ``cfg`` itself (the data sheet values)."""
    m = cfg.model
    if m.valve_map != "identified":
        return cfg
    return cfg.replace(
        **{
            "valve.sonic_conductance_m3_per_s_pa": m.valve_sonic_conductance_m3_per_s_pa,
            "valve.critical_ratio": m.valve_critical_ratio,
            "valve.null_voltage_v": m.valve_null_voltage_v,
            "valve.dead_zone_v": m.valve_dead_zone_v,
        }
    )


def chamber_volumes(v10: float, v20: float, area: float, stroke: float, y: float):
    """(V1, V2) [m³] at position y (eqs. 2, 3), floored at 1 % of the dead volumes (end-stop
    penetration), as the controller's model computes them."""
    v1 = v10 + area * y
    v2 = v20 + area * (stroke - y)
    if v1 < 0.01 * v10:
        v1 = 0.01 * v10
    if v2 < 0.01 * v20:
        v2 = 0.01 * v20
    return v1, v2


def sat(x: float) -> float:
    """Saturation function: x clipped to [-1, 1]."""
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


class GainRamp:
    """Bumpless live gain change (not in the paper): the gain attributes ``names`` of a controller
    move linearly from the values in force to new targets, ``1/n`` of the way per sample, so that
    a gain step cannot step the pressure demand ``pΔd`` (a step beyond Φ saturates the switching
    term, and the valve, for that sample). ``left`` = samples still to go (0: not ramping)."""

    __slots__ = ("names", "left", "_n", "_moves")

    def __init__(self, names: tuple):
        self.names = names
        self.left = 0
        self._n = 0
        self._moves: tuple = ()

    def start(self, owner, targets: tuple, n: int) -> None:
        """Ramp ``owner``'s gains from their values now to ``targets`` over ``n`` samples (0: at
        once). A start during a ramp starts from the intermediate values (no jump)."""
        self._moves = tuple(
            (name, getattr(owner, name, b), b) for name, b in zip(self.names, targets)
        )
        if all(a == b for _name, a, b in self._moves):
            n = 0
        self._n = self.left = max(0, n)
        if n <= 0:
            self.finish(owner)

    def finish(self, owner) -> None:
        """The targets at once."""
        for name, _a, b in self._moves:
            setattr(owner, name, b)
        self.left = 0

    def step(self, owner) -> None:
        """One sample of the ramp (called before the law runs); the last lands on the targets."""
        left = self.left - 1
        if left <= 0:
            self.finish(owner)
            return
        self.left = left
        f = (self._n - left) / self._n
        for name, a, b in self._moves:
            setattr(owner, name, a + f * (b - a))


class _LiveConfig:
    """Configuration hand-over shared by the controllers: :meth:`configure` only stages the new
    AxisConfig (one reference store); :meth:`update` takes it at its start, between two samples
    and never inside one, also when ``configure`` runs in another thread; the gains then ramp over
    ``controller.gain_ramp_s`` (:class:`GainRamp`), everything else applies at once. ``reset``
    takes a staged configuration and ends a ramp at once (the law restarts anyway). A controller
    names its ramped attributes in ``GAINS`` and defines ``_load(cfg)`` (everything else) and
    ``_gains(cfg)`` (the targets of ``GAINS``, same order)."""

    GAINS: tuple = ()

    def _init_config(self, cfg: AxisConfig) -> None:
        self.ramp = GainRamp(self.GAINS)
        self._staged = cfg
        self._take(cfg, ramp=False)

    def configure(self, cfg: AxisConfig) -> None:
        """Stage ``cfg``: taken at the start of the next :meth:`update` (keeps the filter state)."""
        self._staged = cfg

    def _take(self, cfg: AxisConfig, ramp: bool) -> None:
        self.cfg = self._taken = cfg
        self._load(cfg)
        k = cfg.controller
        n = int(round(k.gain_ramp_s * k.control_rate_hz)) if ramp else 0
        self.ramp.start(self, self._gains(cfg), n)

    def _sync(self) -> None:
        """Start of a sample: take a staged configuration, advance a gain ramp."""
        if self._staged is not self._taken:
            self._take(self._staged, ramp=True)
        if self.ramp.left:
            self.ramp.step(self)

    def _sync_reset(self) -> None:
        if self._staged is not self._taken:
            self._take(self._staged, ramp=False)
        self.ramp.finish(self)


class FrictionFeedforward:
    """Friction compensation from the identified model (``model`` section; an extension, not in
    the paper; docs/MODEL.md §5.3): the friction force F̂ the axis is expected to meet at the
    reference velocity ẏ_d, added to the desired force g_d of (16), and its rate to dpΔd/dt.

    * ``stribeck``: the LuGre steady state F̂ = sgn(ẏ_d)·g(ẏ_d) + σ2·ẏ_d, g(v) = F_C + (F_S - F_C)·
      exp(-(v/v_s)²), faded linearly to zero for |ẏ_d| below ``friction_velocity_band_m_s``;
    * ``lugre``: a LuGre observer driven by ẏ_d (dz/dt = ẏ_d - σ0·|ẏ_d|·z/g(ẏ_d),
      F̂ = σ0·z + σ1·dz/dt + σ2·ẏ_d), which turns the force over through presliding at a reversal
      as the axis does, instead of at one speed.

    Only identified values are used, never the plant's ``friction`` section. Plain floats.
    """

    __slots__ = ("kind", "fc", "fs_fc", "inv_vs2", "s0", "s1", "s2", "band", "gain", "z", "dt")

    def __init__(self, cfg: AxisConfig):
        m = cfg.model
        self.kind = m.friction_compensation
        self.fc = m.coulomb_n
        self.fs_fc = max(0.0, m.static_n - m.coulomb_n)
        self.inv_vs2 = 1.0 / (m.stribeck_velocity_m_s * m.stribeck_velocity_m_s)
        self.s0, self.s1, self.s2 = m.sigma0_n_per_m, m.sigma1_n_s_per_m, m.viscous_n_s_per_m
        self.band = m.friction_velocity_band_m_s
        self.gain = m.compensation_fraction
        self.dt = 1.0 / cfg.controller.control_rate_hz
        self.z = 0.0

    def reset(self, vd: float = 0.0) -> None:
        self.z = 0.0 if vd == 0.0 else math.copysign(self._g(vd), vd) / self.s0

    def _g(self, v: float) -> float:
        return self.fc + self.fs_fc * math.exp(-v * v * self.inv_vs2)

    def force(self, vd: float, ad: float):
        """(F̂ [N], dF̂/dt [N/s]) for the reference velocity and acceleration; advances the
        observer by one sample (lugre)."""
        if self.kind == "lugre":
            g = self._g(vd)
            a = self.s0 * abs(vd) / g
            zd = vd - a * self.z
            f = self.s0 * self.z + self.s1 * zd + self.s2 * vd
            # rate: σ0·ż + σ2·ÿ_d (the σ1 term's rate is left out: it is a derivative of ż)
            fd = self.s0 * zd + self.s2 * ad
            ah = a * self.dt
            if ah < 1e-9:
                self.z += zd * self.dt
            else:  # exact for a frozen ẏ_d (as the plant's LuGre.advance_z)
                e = math.exp(-ah)
                self.z = self.z * e + vd * (1.0 - e) / a
            return self.gain * f, self.gain * fd
        av = abs(vd)
        if av == 0.0:
            return 0.0, 0.0
        e = self.fs_fc * math.exp(-vd * vd * self.inv_vs2)
        g = self.fc + e
        dg = -2.0 * vd * self.inv_vs2 * e  # dg/dv
        if av < self.band:  # fade: F̂ = (ẏ_d/band)·g + σ2·ẏ_d
            r = vd / self.band
            f = r * g + self.s2 * vd
            df = g / self.band + r * dg + self.s2
        else:
            f = math.copysign(g, vd) + self.s2 * vd
            df = (dg if vd > 0.0 else -dg) + self.s2  # d(sgn(v)·g)/dv = sgn(v)·dg/dv
        return self.gain * f, self.gain * df * ad


class CascadeController(_LiveConfig):
    """Cascade law with a fixed sample time ``1/control_rate_hz``.

    Call :meth:`update` once per sample with the measurement and the reference; it returns the
    valve voltage [V] to hold until the next sample. Internal signals of the last sample are
    attributes (and :meth:`signals`).
    """

    #: Ramped on a live change (:class:`GainRamp`): M̂, K_D, λ, k, Φ, kp, q.
    GAINS = ("m_hat", "kd", "lam", "k", "phi", "kp", "q")

    def __init__(self, cfg: AxisConfig):
        self._init_config(cfg)
        self.reset()

    def _gains(self, cfg: AxisConfig) -> tuple:
        k = cfg.controller
        return (
            k.mass_estimate_kg,
            k.kd_n_s_per_m,
            k.lambda_per_s,
            k.k_pa_per_s,
            k.boundary_layer_pa,
            k.kp_pressure_per_s,
            k.reaching_rate_per_s,
        )

    def _load(self, cfg: AxisConfig) -> None:
        c, g, k = cfg.cylinder, cfg.gas, cfg.controller
        self.valve = ValveModel(model_config(cfg))
        self.friction_ff = (
            FrictionFeedforward(cfg) if cfg.model.friction_compensation != "none" else None
        )
        m = cfg.model
        # inertia the law's M̂ does not carry (§5.3); 0 without an identified mass
        self.m_ff = m.mass_kg - k.mass_estimate_kg if m.mass_feedforward and m.mass_kg > 0 else 0.0
        self.A = c.area_m2
        self.L = c.stroke_m
        self.V10 = c.dead_volume_1_m3
        self.V20 = c.dead_volume_2_m3
        self.r = g.heat_ratio
        self.dt = 1.0 / k.control_rate_hz
        self.coupling = k.coupling_term
        self.accel_source = k.acceleration_source
        self._uses_meas = k.acceleration_source == "measured"
        wf = 2.0 * math.pi * k.acceleration_filter_hz * self.dt
        self.acc_alpha = wf / (1.0 + wf)
        self.limit = k.pressure_demand_limit
        self.p_lim = g.supply_pressure_pa - g.atmosphere_pressure_pa
        self.g_min = k.g_min_pa_per_s
        self.safe_voltage = k.safe_voltage_v

    def reset(self) -> None:
        self._sync_reset()
        self.y_err = self.v_err = self.s = self.g_d = 0.0
        self.p_delta_d = self.p_delta_dot_d = self.p_delta_err = 0.0
        self.h_hat = self.u_hat = self.accel_used = self.opening = 0.0
        self.voltage = self.safe_voltage
        self.saturated = False
        self.fault = False
        self.prediction_s = 0.0
        self._v_prev = None
        self._acc_f = 0.0
        self.friction_n = 0.0
        self._ff_started = False

    def volumes(self, y: float):
        """(V1, V2) [m³] of the law's model at position y (:func:`chamber_volumes`)."""
        return chamber_volumes(self.V10, self.V20, self.A, self.L, y)

    def _acceleration(self, v, p_delta, a_meas, ad):
        src = self.accel_source
        if src == "measured":
            return a_meas
        if src == "model":
            return self.A * p_delta / self.m_hat
        if src == "reference":
            return ad
        # differentiator: first-order filtered backward difference of the velocity
        if self._v_prev is None:
            self._v_prev = v
            self._acc_f = ad
            return ad
        raw = (v - self._v_prev) / self.dt
        self._v_prev = v
        self._acc_f += self.acc_alpha * (raw - self._acc_f)
        return self._acc_f

    def update(self, y, v, p1, p2, a_meas, yd, vd, ad, jd) -> float:
        """One controller sample. Inputs: y [m], ẏ [m/s], p1, p2 [Pa abs], measured ÿ [m/s²]
        (used only with ``acceleration_source = measured``), reference y_d, ẏ_d, ÿ_d, y⃛_d.
        Returns the valve voltage U [V].

        Any NaN/inf input gives the safe (null) voltage and sets :attr:`fault` (the ROS node reports
        it); the internal state is left as it was so that valid data resumes cleanly."""
        if self.ramp.left or self._staged is not self._taken:
            self._sync()
        if not math.isfinite(
            y + v + p1 + p2 + yd + vd + ad + jd + (a_meas if self._uses_meas else 0.0)
        ):
            self.fault = True
            self.saturated = False
            self.voltage = self.safe_voltage
            return self.safe_voltage
        self.fault = False
        lam, kd, m_hat, A = self.lam, self.kd, self.m_hat, self.A
        e = y - yd
        de = v - vd
        p_delta = p1 - p2
        acc = self._acceleration(v, p_delta, a_meas, ad)
        dde = acc - ad
        s = de + lam * e  # (17)
        yr_dd = ad - lam * de
        g_d = m_hat * yr_dd - kd * s  # (16)
        p_d_dot = (m_hat * (jd - lam * dde) - kd * (dde + lam * de)) / A
        if self.m_ff != 0.0:
            g_d += self.m_ff * ad
            p_d_dot += self.m_ff * jd / A
        ff = self.friction_ff
        if ff is not None:  # identified friction at the reference velocity (§5.3)
            if not self._ff_started:
                ff.reset(vd)
                self._ff_started = True
            f_hat, f_rate = ff.force(vd, ad)
            self.friction_n = f_hat
            g_d += f_hat
            p_d_dot += f_rate / A
        p_d = g_d / A  # (12)
        if self.limit:
            if p_d > self.p_lim:
                p_d, p_d_dot = self.p_lim, 0.0
            elif p_d < -self.p_lim:
                p_d, p_d_dot = -self.p_lim, 0.0
        p_err = p_delta - p_d
        v1, v2 = self.volumes(y)
        h_hat = -self.r * A * v * (p1 / v1 + p2 / v2)  # (10)
        if self.phi > 0.0:
            sw = sat(p_err / self.phi)
        else:
            sw = 1.0 if p_err > 0.0 else (-1.0 if p_err < 0.0 else 0.0)
        u_hat = p_d_dot - h_hat - self.k * sw - self.kp * p_err  # (21)
        if self.q != 0.0:  # a proportional reaching rate beyond the layer (V̇ only falls)
            phi = self.phi
            if p_err > phi:
                u_hat -= self.q * (p_err - phi)
            elif p_err < -phi:
                u_hat -= self.q * (p_err + phi)
        if self.coupling:
            u_hat -= A * s
        voltage, opening, saturated = self.valve.invert(u_hat, p1, p2, v1, v2, self.g_min)
        self.y_err, self.v_err, self.s, self.g_d = e, de, s, g_d
        self.p_delta_d, self.p_delta_dot_d, self.p_delta_err = p_d, p_d_dot, p_err
        self.h_hat, self.u_hat, self.accel_used = h_hat, u_hat, acc
        self.opening, self.voltage, self.saturated = opening, voltage, saturated
        return voltage

    def signals(self):
        """Internal signals of the last sample, in :data:`SIGNAL_NAMES` order."""
        return (
            self.y_err,
            self.v_err,
            self.s,
            self.g_d,
            self.p_delta_d,
            self.p_delta_dot_d,
            self.p_delta_err,
            self.h_hat,
            self.u_hat,
            self.accel_used,
            self.opening,
            self.voltage,
            1.0 if self.saturated else 0.0,
            self.prediction_s,
        )

    def lyapunov(self, mass_kg: float) -> float:
        """V = ½·M·s² + ½·P·ỹ² + ½·p̃Δ² with P = 2λK_D (paper eqs. 19, 24, 27), mixed SI units.

        ``mass_kg`` is the plant mass M (the ideal case has M̂ = M)."""
        P = 2.0 * self.lam * self.kd
        return 0.5 * mass_kg * self.s**2 + 0.5 * P * self.y_err**2 + 0.5 * self.p_delta_err**2


class PidController(_LiveConfig):
    """Baseline: PID on the position error straight to the valve voltage, optional pressure
    feedforward.

    ``u = -(kp·ỹ + ki·∫ỹ + kd·dỹ)`` [V about the null voltage]; with ``pressure_feedforward`` a
    pressure loop adds ``kp_p·(M̂·ÿ_d/A - pΔ)``. Same :meth:`update` / :meth:`signals` interface as
    :class:`CascadeController`; signals that do not exist for a PID are reported as 0.
    """

    #: Ramped on a live change (:class:`GainRamp`).
    GAINS = ("kp", "ki", "kd", "kpp")

    def __init__(self, cfg: AxisConfig):
        self._init_config(cfg)
        self.reset()

    def _gains(self, cfg: AxisConfig) -> tuple:
        p = cfg.pid
        return p.kp_v_per_m, p.ki_v_per_m_s, p.kd_v_s_per_m, p.kp_pressure_v_per_pa

    def _load(self, cfg: AxisConfig) -> None:
        p = cfg.pid
        self.valve = ValveModel(cfg)
        self.dt = 1.0 / cfg.controller.control_rate_hz
        self.i_lim = p.integral_limit_v
        self.ff = p.pressure_feedforward
        self.A = cfg.cylinder.area_m2
        self.m_hat = cfg.controller.mass_estimate_kg
        self.safe_voltage = cfg.controller.safe_voltage_v

    def reset(self) -> None:
        self._sync_reset()
        self.integral = 0.0
        self.y_err = self.v_err = self.p_delta_d = self.p_delta_err = 0.0
        self.opening = 0.0
        self.voltage = self.safe_voltage
        self.saturated = False
        self.fault = False
        self.prediction_s = 0.0

    def update(self, y, v, p1, p2, a_meas, yd, vd, ad, jd) -> float:
        if self.ramp.left or self._staged is not self._taken:
            self._sync()
        if not math.isfinite(y + v + p1 + p2 + yd + vd + ad + jd):
            self.fault, self.saturated, self.voltage = True, False, self.safe_voltage
            return self.safe_voltage
        self.fault = False
        e = y - yd
        de = v - vd
        self.integral += self.ki * e * self.dt
        if self.integral > self.i_lim:
            self.integral = self.i_lim
        elif self.integral < -self.i_lim:
            self.integral = -self.i_lim
        u = -(self.kp * e + self.integral + self.kd * de)
        p_d = 0.0
        if self.ff:
            p_d = self.m_hat * ad / self.A
            u += self.kpp * (p_d - (p1 - p2))
        full = self.valve.u_full
        opening = u / full
        voltage, sat_ = self.valve.voltage(opening)
        self.y_err, self.v_err, self.p_delta_d = e, de, p_d
        self.p_delta_err = (p1 - p2) - p_d
        self.opening, self.voltage, self.saturated = opening, voltage, sat_
        return voltage

    def signals(self):
        return (
            self.y_err,
            self.v_err,
            0.0,
            0.0,
            self.p_delta_d,
            0.0,
            self.p_delta_err,
            0.0,
            0.0,
            0.0,
            self.opening,
            self.voltage,
            1.0 if self.saturated else 0.0,
            self.prediction_s,
        )


class DelayCompensator:
    """Loop-delay compensation by state prediction (an extension, not in the paper;
    docs/MODEL.md §5.4).

    A command computed from the sample taken at t acts on the valve only at t + τ (computation
    and transport). The cascade's mechanical loop at λ·K_D = 50 000 N/m loses stability beyond
    about 1 ms of such delay. The compensator lets the law act on the state predicted to t + τ;
    the caller evaluates the reference at t + τ. Two modes (``controller.delay_compensation_mode``):

    * ``kinematic``: y and ẏ with constant acceleration (y + τ·ẏ + τ²·ÿ/2, ẏ + τ·ÿ), ÿ the finite
      difference of the last two samples' velocities; the pressures as sampled. τ is the
      sample's age (variable), capped at ``controller.delay_compensation_max_s``.
    * ``full_state``: for a valve side that latches each command at its next sample, so that
      τ is one period (the first sample instant after the command's expected arrival, in the
      ROS node: more periods when it computes late) and the command in force over [t, t + τ]
      is the law's previous output.
      The pressures are integrated over τ (Heun) with that command, the chamber equations
      (2), (3) and the law's valve map; ÿ is the finite difference moved on by the change of
      the pneumatic force A·ΔpΔ/M (identified mass ``model.mass_kg``; friction and load held
      over τ, a disturbance-observer form that needs no friction model), trapezoidal over τ.

    Limit: a *missing* or late command (the valve holding a command for two periods or more) is
    not compensated. The recorded ``y_err_m`` and ``v_err_m_s`` stay the errors *at the sample*
    (what the axis did); the other signals are those of the predicted state the law acted on;
    ``prediction_s`` is τ. Evidence: docs/decisions/robust-preset.md,
    docs/decisions/loop-delay.md.
    """

    def __init__(self, max_gap_s: float = 0.01, cfg: Optional[AxisConfig] = None):
        #: Samples further apart than this [s] give no acceleration estimate (ÿ = 0 then).
        self.max_gap_s = max_gap_s
        self.full = cfg is not None and cfg.controller.delay_compensation_mode == "full_state"
        if self.full:
            c, g, m = cfg.cylinder, cfg.gas, cfg.model
            self.A, self.L = c.area_m2, c.stroke_m
            self.V10, self.V20 = c.dead_volume_1_m3, c.dead_volume_2_m3
            self.r = g.heat_ratio
            #: the valve map the law inverts (identified or nominal), for any controller kind
            self.valve = ValveModel(model_config(cfg))
            #: A/M [m²/kg]: the acceleration per Pa of pΔ (identified mass; 0 if unknown)
            self.A_m = c.area_m2 / m.mass_kg if m.mass_kg > 0.0 else 0.0
        self.reset()

    def reset(self) -> None:
        self._v = 0.0
        self._dp = 0.0
        self._have = False
        self.accel = 0.0

    def _pressure_rates(self, o, p1, p2, y, v):
        """(dp1/dt, dp2/dt) [Pa/s] of (2), (3) at opening ``o``."""
        A = self.A
        v1, v2 = chamber_volumes(self.V10, self.V20, A, self.L, y)
        valve = self.valve
        q1, q2 = valve.flows(o, p1, p2)
        rRT = valve.rRT
        return (
            (rRT * q1 - self.r * A * v * p1) / v1,
            (self.r * A * v * p2 - rRT * q2) / v2,
        )

    def predict(self, u, y, v, p1, p2, h):
        """(y, ẏ, p1, p2) after ``h`` [s] under the voltage ``u`` (full_state)."""
        o = self.valve.opening(u)
        d1, d2 = self._pressure_rates(o, p1, p2, y, v)
        a0 = self.accel
        y_e, v_e = y + h * v, v + h * a0
        e1, e2 = self._pressure_rates(o, p1 + h * d1, p2 + h * d2, y_e, v_e)
        p1n, p2n = p1 + 0.5 * h * (d1 + e1), p2 + 0.5 * h * (d2 + e2)
        # the force changes with the pressures; friction and load held over h
        a1 = a0 + self.A_m * ((p1n - p2n) - (p1 - p2))
        return y + h * (v + h * (2.0 * a0 + a1) / 6.0), v + 0.5 * h * (a0 + a1), p1n, p2n

    def update(self, ctrl, y, v, p1, p2, a_meas, gap_s, tau_s, ref, ref_ahead) -> float:
        """The valve voltage [V] of ``ctrl`` for the sample (y [m], ẏ [m/s], p1, p2 [Pa], measured
        ÿ [m/s²] as for ``ctrl.update``) taken ``gap_s`` [s] after the previous one, acting
        ``tau_s`` [s] after it was taken; ``ref`` is the reference (y_d, ẏ_d, ÿ_d, y⃛_d) at the
        sample time, ``ref_ahead`` at sample time + τ."""
        dp = p1 - p2
        if self._have and 0.0 < gap_s <= self.max_gap_s:
            self.accel = (v - self._v) / gap_s
            if self.full:  # the difference is ÿ half a gap ago: on to now with the force
                self.accel += 0.5 * self.A_m * (dp - self._dp)
        else:
            self.accel = 0.0
        self._v = v
        self._dp = dp
        self._have = True
        if self.full and tau_s > 0.0:
            # ctrl.voltage: the previous output, in force until the new one is latched
            yp, vp, p1p, p2p = self.predict(ctrl.voltage, y, v, p1, p2, tau_s)
            u = ctrl.update(yp, vp, p1p, p2p, a_meas, *ref_ahead)
        else:
            a = self.accel
            u = ctrl.update(
                y + tau_s * (v + 0.5 * tau_s * a), v + tau_s * a, p1, p2, a_meas, *ref_ahead
            )
        ctrl.y_err = y - ref[0]
        ctrl.v_err = v - ref[1]
        ctrl.prediction_s = tau_s
        return u


def make_controller(cfg: AxisConfig, kind: str | None = None):
    """The controller named by ``kind`` (default ``cfg.simulation.controller``): cascade | pid |
    excitation (the open-loop programme of an identification run)."""
    kind = kind or cfg.simulation.controller
    if kind == "cascade":
        return CascadeController(cfg)
    if kind == "pid":
        return PidController(cfg)
    if kind == "excitation":  # open-loop identification runs (pneumatic_cascade.ident)
        from ..ident.excitation import ExcitationController

        return ExcitationController(cfg)
    raise ValueError(f"simulation.controller = {kind!r}: must be cascade, pid or excitation")
