# Controller node (clutch_controller): the disturbance-observer law by default
# (docs/robustness.md); the paper's controller is the preset paper.yaml.
# Generated from clutch_msgs_config/params.py by `python -m clutch_msgs_config.params yaml DIR`;
# a test keeps it current (docs/parameters.md describes each parameter).
clutch_controller:
  ros__parameters:
    law: disturbance_observer
    engine_pid:
      p: 8.0  # 1/s
      i: 16.0  # 1/s^2
      d: 0.0
      i_clamp_min: -200.0  # rad/s^2
      i_clamp_max: 200.0  # rad/s^2
      u_clamp_min: -1000.0  # rad/s^2
      u_clamp_max: 1000.0  # rad/s^2
      antiwindup_strategy: conditional_integration
      tracking_time_constant: 0.05  # s
      d_filter_time_constant: 0.005  # s
    slip_pid:
      p: 9.0  # 1/s
      i: 16.0  # 1/s^2
      d: 0.0
      i_clamp_min: -500.0  # rad/s^2
      i_clamp_max: 500.0  # rad/s^2
      u_clamp_min: -2000.0  # rad/s^2
      u_clamp_max: 2000.0  # rad/s^2
      antiwindup_strategy: conditional_integration
      tracking_time_constant: 0.05  # s
      d_filter_time_constant: 0.005  # s
    slip_reference:
      shape: smooth
      gamma: 6.4  # 1/s
      undershoot: 0.5  # rad/s
      feedforward: true
      tail_torque_rate: 150.0  # N*m/s
    engine_speed_reference: 100.0  # rad/s
    engine_speed_min: 90.0  # rad/s
    engine_drag_compensation: true
    lock_slip_threshold: 0.15  # rad/s
    lock_dwell: 0.1  # s
    clutch_rate_max: 300.0  # N*m/s
    clamp_rate: 500.0  # N*m/s
    clamp_reference_ratio: 13.65
    stall_guard_horizon: 0.1  # s
    stall_guard:
      margin: 2.0  # rad/s
      lift_floor: false
      headroom: 0.1
      p: 15.0  # N*m*s/rad
      i: 20.0  # N*m/rad
      filter: 0.02  # s
    observer:
      engine_bandwidth: 40.0  # rad/s
      driveline_bandwidth: 5.0  # rad/s
      damping: 0.7
      ramp: true
      engine_lag: 0.025  # s
      clutch_lag: 0.025  # s
      sensor_delay: 0.0  # s
      late_lock: true
      clutch_command_filter: 0.01  # s
      slip_filter: 0.02  # s
      terminal_slip: 5.0  # rad/s
      terminal_catch_up: 5.0  # 1/s^2
      terminal_catch_up_margin: 1.0  # rad/s
      terminal_bandwidth: 8.0  # rad/s
      terminal_engine_filter: 0.05  # s
      hold_engine_reserve: 30.0  # rad/s^2
      hold_clutch_margin: 0.6
    friction_belief:
      stribeck_speed: 0.0  # rad/s
      damping_gain: 4.0
      static_margin: 0.03
      stick_release: 0.1  # s
      terminal_undershoot: 0.1  # rad/s
      terminal_rate: 2.5  # 1/s
    drive_away_acceleration: 20.0  # rad/s^2
    feedback_timeout: 0.1  # s
    frozen_feedback_timeout: 0.5  # s
    model_error:
      gear: 0
      mass: 0.0
      engine_inertia: 0.0
      clutch_inertia: 0.0
      gearbox_inertia: 0.0
    vehicle_mismatch: adopt
    enabled: true
    open_loop:
      enabled: false
      engine_torque: 60.0  # N*m
      clutch_torque: 50.0  # N*m
