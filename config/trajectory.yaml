# Reference trajectory. Paper: y_d = L/2 + 0.45 sin(2 t) (about mid-stroke, docs/MODEL.md §1.2), entered
# from the axis' current position at rest by a C3 blend over soft_start_s (the bare sinusoid starts
# at 0.9 m/s, which would demand about 32 bar from rest).
/**:
  ros__parameters:
    trajectory:
      type: sinusoid              # sinusoid | point_to_point | filtered_step
      center_m: 0.5
      amplitude_m: 0.45
      omega_rad_s: 2.0
      phase_rad: 0.0
      soft_start_s: 2.0
      start_m: 0.5
      goal_m: 0.8
      move_time_s: 1.0
      t_step_s: 0.5
      time_constant_s: 0.05
      margin_m: 0.01
      v_max_m_s: 2.0
      a_max_m_s2: 50.0
      # ROS trajectory node only: one message every 10 control periods carrying 20 points one
      # period apart (10 ms of preview beyond the next message, so a late message costs nothing)
      publish_every_ticks: 10
      preview_points: 20
      # start when a controller (subscribes reference, publishes valve_command) is matched
      wait_for_controller: true
