# Decoupling controller (clutch_controller). Gains: the paper's section V.
clutch_controller:
  ros__parameters:
    engine_pid: {p: 0.875, i: 0.012, d: 0.017, i_clamp_min: -200.0, i_clamp_max: 200.0,
                 u_clamp_min: -1000.0, u_clamp_max: 1000.0,
                 antiwindup_strategy: conditional_integration,
                 tracking_time_constant: 0.05, d_filter_time_constant: 0.005}
    slip_pid: {p: 1.52, i: 0.0085, d: 0.018, i_clamp_min: -500.0, i_clamp_max: 500.0,
               u_clamp_min: -2000.0, u_clamp_max: 2000.0,
               antiwindup_strategy: conditional_integration,
               tracking_time_constant: 0.05, d_filter_time_constant: 0.005}
    slip_reference: {gamma: 5.0, feedforward: true}   # 1/s
    engine_speed_reference: 100.0  # rad/s
    engine_speed_min: 90.0         # rad/s
    engine_drag_compensation: true
    lock_slip_threshold: 0.3       # rad/s
    clutch_rate_max: 120.0         # N*m/s, capacity rise rate (not in the paper: see docs)
    clamp_rate: 500.0              # N*m/s
    feedback_timeout: 0.1          # s
    enabled: true
