# The paper's controller (IJERT DOI 10.17577/IJERTV2IS121267 section V, after Dassen TU/e
# 2003.73) as a preset: the decoupling law on the measured speeds with the paper's gains and
# the exponential slip reference. Load it on top of controller.yaml:
#   clutch-sim --params-file <this file>          (clutch-rig, clutch-robustness likewise)
# With it the standard launch is the paper's headline: t_lock 1.525 s, engine min 99.95 rad/s
# (tests/test_observer_law.py checks both).
clutch_controller:
  ros__parameters:
    law: decoupling
    engine_pid: {p: 0.875, i: 0.012, d: 0.017, i_clamp_min: -200.0, i_clamp_max: 200.0,
                 u_clamp_min: -1000.0, u_clamp_max: 1000.0,
                 antiwindup_strategy: conditional_integration,
                 tracking_time_constant: 0.05, d_filter_time_constant: 0.005}
    slip_pid: {p: 1.52, i: 0.0085, d: 0.018, i_clamp_min: -500.0, i_clamp_max: 500.0,
               u_clamp_min: -2000.0, u_clamp_max: 2000.0,
               antiwindup_strategy: conditional_integration,
               tracking_time_constant: 0.05, d_filter_time_constant: 0.005}
    slip_reference: {shape: exponential, gamma: 5.0, undershoot: 0.0, feedforward: true}
    engine_speed_reference: 100.0  # rad/s
    engine_speed_min: 90.0         # rad/s
    engine_drag_compensation: true
    lock_slip_threshold: 0.3       # rad/s
    lock_dwell: 0.0                # s: lock-up as soon as the slip is inside the band
    clutch_rate_max: 120.0         # N*m/s, capacity rise rate (not in the paper: see docs)
    clamp_rate: 500.0              # N*m/s
    stall_guard_horizon: 0.1       # s
