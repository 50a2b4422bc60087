# Latency-tolerant 1 kHz preset: what the ROS system (pneumatic-cascade up, launch/axis.launch.py)
# runs by default. Load it after controller.yaml.
# Why: over DDS the valve command of a sample reaches the simulated valve (latched at its next
# sample) a tick after the sample, later on a loaded machine. The tuned default (K_D = 1500,
# k/Phi = 1000 1/s, dead-beat pressure loop) needs zero delay. This preset's K_D*T_s/M = 0.67 at
# 0.3 kg and k/Phi = 200 1/s keep both loops stable with a full tick of delay, at the price of
# accuracy (lambda*K_D = 50 000 N/m). Offline check:
#   pneumatic-cascade simulate --config ... --set simulation.command_delay_s=0.001
# Loop-delay compensation (DelayCompensator, not in the paper, docs/MODEL.md §5.4): the valve side
# latches each command at its next sample (simulator.actuation: next_sample, axis.yaml), and the
# law acts on y, ẏ, p1, p2 predicted over that period (full_state).
# A held or missed command (a stalled I/O cycle) leaves a pressure error far outside the boundary
# layer, which the switching term alone closes at k = 5 MPa/s: reaching_rate_per_s adds a rate
# proportional to the excess beyond Phi (docs/MODEL.md §5.1), nothing inside the layer.
# Figures: docs/decisions/robust-preset.md, docs/decisions/loop-delay.md,
# docs/decisions/hardware-cycle.md.
/**:
  ros__parameters:
    controller:
      delay_compensation: true
      delay_compensation_mode: full_state
      max_following_error_m: 0.05   # latch the safe voltage beyond 50 mm (normal: a few mm)
      kd_n_s_per_m: 200.0
      lambda_per_s: 250.0
      k_pa_per_s: 5.0e6
      boundary_layer_pa: 25000.0
      reaching_rate_per_s: 20.0
