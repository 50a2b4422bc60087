# Cascade controller, TUNED DEFAULT for a 1 kHz control rate (the paper's gains are in
# controller_paper.yaml). Differences to the paper-faithful preset, and why:
#  * acceleration_source: reference (paper: the measured acceleration). The acceleration error enters
#    dp_delta_d/dt with the gain (K_D + M_hat*lambda)/A; through the plant this closes a loop with the
#    pole (K_D + M_hat*lambda)/M = 5000 1/s at M = 0.3 kg, far above 1/T_s = 1000 1/s, which makes the
#    1 kHz loop oscillate (docs/MODEL.md §8.1). Using ddy ~ ddy_d drops that loop and needs no
#    accelerometer on hardware.
#  * k = 5e6 Pa/s with a boundary layer Phi = 5 kPa (paper: k = 5000, sgn): k = 5000 Pa/s reaches
#    only 0.05 bar/s, so any transient that saturates the valve winds p_tilde up for seconds
#    (docs/MODEL.md §5.1); k/Phi = 1000 1/s makes the discrete pressure loop close to dead-beat at 1 kHz.
#  * lambda = 60 1/s (paper 50): lambda*K_D = 90 000 N/m keeps the 30 kg error under 1.5 mm peak / 1 mm
#    RMS with 84 N of unmodelled friction and 53 N of mass-mismatch force.
#  * the pressure demand is clamped to +-(p_s - p_atm) (a demand the valve cannot meet only winds up).
# Known limit: at M = 0.3 kg, K_D*T_s/M = 5, so the mechanical loop is beyond what 1 kHz can resolve:
# the error stays small (about 1.2 mm) but the valve chatters between its limits on ~7 % of the ticks.
# For light payloads use controller_light_payload.yaml.
/**:
  ros__parameters:
    controller:
      control_rate_hz: 1000.0
      mass_estimate_kg: 0.3       # M_hat: fixed, as in the paper
      kd_n_s_per_m: 1500.0
      lambda_per_s: 60.0
      k_pa_per_s: 5.0e6
      boundary_layer_pa: 5.0e3
      kp_pressure_per_s: 0.0
      coupling_term: true
      acceleration_source: reference
      acceleration_filter_hz: 100.0
      pressure_demand_limit: true
      g_min_pa_per_s: 1.0
      safe_voltage_v: 5.0
      sensor_timeout_s: 0.01
      reference_timeout_s: 0.05
    pid:                          # baseline (simulation.controller: pid); gains from a grid search
                                  # over kp, kd, ki for the worst peak error of 0.3, 1 and 30 kg
      kp_v_per_m: 600.0
      ki_v_per_m_s: 200.0
      kd_v_s_per_m: 40.0
      integral_limit_v: 2.0
      pressure_feedforward: false
      kp_pressure_v_per_pa: 1.0e-5
