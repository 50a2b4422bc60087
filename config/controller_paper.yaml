# Paper-faithful preset (seed paper §5): K_D = 1500, lambda = 50, k = 5000, sgn, measured
# acceleration, no pressure-demand clamp, no compensation from an identified model. Load it after
# controller.yaml (and after an identified model: it switches the compensation off). It is a
# continuous-time design: it works at 10 kHz (simulation.control_rate) and, from about 1.5 kg up,
# at 1 kHz; with k = 5000 Pa/s any transient that saturates the valve leaves a long-lived
# pressure-error offset (docs/MODEL.md §5.1, §6.3).
/**:
  ros__parameters:
    controller:
      kd_n_s_per_m: 1500.0
      lambda_per_s: 50.0
      k_pa_per_s: 5000.0
      boundary_layer_pa: 0.0      # sgn
      kp_pressure_per_s: 0.0
      acceleration_source: measured
      pressure_demand_limit: false
    model:
      friction_compensation: none
      mass_feedforward: false
      valve_map: nominal
