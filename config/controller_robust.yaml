# Latency-tolerant 1 kHz preset: what the ROS system (pneumatic-cascade up, launch/axis.launch.py)
# runs by default. Load it after controller.yaml.
# Why: over DDS the valve command of a sample reaches the (causally held) simulated valve 0.7 ms (p50)
# to 1.9 ms (p99) after the sample here, more on a loaded machine. The tuned default (K_D = 1500,
# k/Phi = 1000 1/s, dead-beat pressure loop) needs zero delay: offline with a 0.7 ms command delay it
# degrades to 17-39 mm at 0.3-1 kg. Here K_D*T_s/M = 0.67 at 0.3 kg and k/Phi = 200 1/s keep both loops
# stable with a full tick of delay, at the price of accuracy (lambda*K_D = 50 000 N/m):
#   offline, no delay:   1.68 mm peak at 0.3-3 kg, 1.74 mm at 10 kg, 2.8 mm at 30 kg
#   offline, 0.1-0.8 ms: 1.68 mm at 1 kg (the peak does not change; 0.9 ms: 1.68, 0.99 ms: 4.1)
#   offline, 1 ms delay: 4.8 mm at 0.3 kg, 4.2 mm at 1 kg, 1.7 mm at 3-10 kg, 2.9 mm at 30 kg
# (pneumatic-cascade simulate --config ... --set simulation.command_delay_s=0.001)
# Loop-delay compensation (DelayCompensator, not in the paper): the node predicts y and ẏ over the
# measured sample age + 0.1 ms before the law runs. Offline (simulation.command_delay_s = delay):
#   without: 1.68 mm up to 0.9 ms, 4.2 mm at 1 ms, 23 mm at 1.5 ms, 27 mm at 2 ms (1 kg)
#   with:    1.68 mm up to 1.5 ms, 2.1 mm at 2 ms, 4.5 mm at 3 ms; at 0.3 kg 1.9 mm at 1 ms
# Over DDS the delay is 0.7 ms p50 but several ms on a loaded machine, where the uncompensated
# loop reached 24-27 mm in 2 of 3 runs here.
/**:
  ros__parameters:
    controller:
      delay_compensation: true
      max_following_error_m: 0.05   # latch the safe voltage beyond 50 mm (normal here: < 2 mm)
      kd_n_s_per_m: 200.0
      lambda_per_s: 250.0
      k_pa_per_s: 5.0e6
      boundary_layer_pa: 25000.0
