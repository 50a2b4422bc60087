# One servo-pneumatic axis: cylinder, air, valve, plant (load, friction, end stops), ROS simulator.
# ROS 2 params-file format: `--ros-args --params-file config/axis.yaml` for every node, and
# `pneumatic-cascade simulate --config config/axis.yaml ...` offline. SI units, absolute pressures.
# Values: the paper's simulation and the friction working set of docs/MODEL.md (sigma1 lowered to the
# dissipativity bound sigma2*F_C/(F_S-F_C) = 180 N s/m).
/**:
  ros__parameters:
    cylinder:
      area_m2: 4.19e-4            # A (paper §5)
      stroke_m: 1.0               # L
      dead_volume_1_m3: 1.96e-6   # V10
      dead_volume_2_m3: 4.91e-6   # V20
    gas:
      heat_ratio: 1.4
      gas_constant_j_per_kg_k: 286.9
      temperature_k: 293.15
      supply_pressure_pa: 7.0e5   # 6 bar gauge [assumption, docs/MODEL.md §3.1]
      atmosphere_pressure_pa: 1.013e5
    valve:                        # Festo MPYE-5-1/8-HF class, ISO 6358 per edge [assumption §3.2]
      sonic_conductance_m3_per_s_pa: 2.75e-8
      critical_ratio: 0.3
      laminar_ratio: 0.999
      reference_density_kg_m3: 1.185
      reference_temperature_k: 293.15
      null_voltage_v: 5.0
      voltage_min_v: 0.0
      voltage_max_v: 10.0
      full_opening_v: 5.0
      dead_zone_v: 0.0
      polarity: 1                 # flip to -1 if U > 5 V empties chamber 1 on your rig
      spool_dynamics: false
      spool_bandwidth_hz: 100.0
      spool_damping: 0.7
    friction:                     # LuGre, plant only: the controller does not know it
      enabled: true
      sigma0_n_per_m: 1.0e6
      sigma1_n_s_per_m: 150.0
      sigma2_n_s_per_m: 60.0
      coulomb_n: 30.0
      static_n: 40.0
      stribeck_velocity_m_s: 0.02
    plant:
      mass_kg: 1.0                # payload + piston; the controller keeps M_hat = 0.3 kg
      external_force_n: 0.0
      end_stop_stiffness_n_per_m: 1.0e7
      end_stop_damping_n_s_per_m: 2.0e3
      initial_position_m: 0.5
      initial_velocity_m_s: 0.0
      initial_pressure_1_pa: 4.0e5
      initial_pressure_2_pa: 4.0e5
      max_substep_s: 5.0e-4
    simulation:
      duration_s: 10.0
      controller: cascade
      start_on_reference: false
      window_start_s: 2.0
      window_periods: 2.0
      log_decimation: 1
    simulator:
      publish_rate_hz: 1000.0
      command_timeout_s: 0.05
      actuation: next_sample      # a command acts from the next sample instant (synchronous I/O)
      position_noise_m: 0.0
      velocity_noise_m_s: 0.0
      pressure_noise_pa: 0.0
      position_quantum_m: 0.0
      pressure_quantum_pa: 0.0
      sensor_delay_s: 0.0
      noise_seed: 1
    recorder:
      output_path: runs/latest
      chunk_size_bytes: 32768
      compression: none
