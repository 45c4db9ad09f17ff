# Controller (clutch_controller): the default is the disturbance-observer law, the
# decoupling law of SPEC 3 on observer estimates (docs/robustness.md: design, bandwidths,
# what it achieves over the Monte-Carlo box). The paper's controller: paper.yaml.
clutch_controller:
  ros__parameters:
    law: disturbance_observer
    engine_pid: {p: 8.0, i: 16.0, d: 0.0, i_clamp_min: -200.0, i_clamp_max: 200.0,
                 u_clamp_min: -1000.0, u_clamp_max: 1000.0,
                 antiwindup_strategy: conditional_integration,
                 tracking_time_constant: 0.05, d_filter_time_constant: 0.005}
    slip_pid: {p: 9.0, i: 16.0, d: 0.0, i_clamp_min: -500.0, i_clamp_max: 500.0,
               u_clamp_min: -2000.0, u_clamp_max: 2000.0,
               antiwindup_strategy: conditional_integration,
               tracking_time_constant: 0.05, d_filter_time_constant: 0.005}
    observer:
      engine_bandwidth: 40.0       # rad/s
      driveline_bandwidth: 5.0     # rad/s
      damping: 0.7
      ramp: true
      engine_lag: 0.025            # s, the middle of the 0-50 ms the actuators may have
      clutch_lag: 0.025            # s
      clutch_command_filter: 0.01  # s, each of two stages
      slip_filter: 0.02            # s
      terminal_slip: 5.0           # rad/s
      terminal_bandwidth: 8.0      # rad/s
      terminal_engine_filter: 0.05  # s
    slip_reference: {shape: smooth, gamma: 6.4, undershoot: 0.5, feedforward: true}
    engine_speed_reference: 100.0  # rad/s
    engine_speed_min: 90.0         # rad/s
    engine_drag_compensation: true
    drive_away_acceleration: 20.0  # rad/s^2
    lock_slip_threshold: 0.15      # rad/s
    lock_dwell: 0.1                # s
    clutch_rate_max: 300.0         # N*m/s
    clamp_rate: 500.0              # N*m/s
    stall_guard_horizon: 0.1       # s
    feedback_timeout: 0.1          # s
    enabled: true
