# 1 kHz preset for light payloads (0.3-3 kg): K_D*T_s/M_min = 0.83 so the mechanical loop is resolved
# at 1 kHz and the valve does not chatter at 0.3 kg; lambda*K_D = 90 000 N/m as in the default.
# Price: the heavy-payload loop is lightly damped (zeta ~ 0.13 at 30 kg), so friction reversals ring
# and the 30 kg peak error grows to about 1.6 mm. Load it after controller.yaml.
/**:
  ros__parameters:
    controller:
      kd_n_s_per_m: 250.0
      lambda_per_s: 360.0
