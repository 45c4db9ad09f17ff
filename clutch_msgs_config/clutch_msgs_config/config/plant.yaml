# Plant node (clutch_plant) settings.
clutch_plant:
  ros__parameters:
    time_mode: realtime            # realtime | lockstep
    control_rate: 1000.0           # Hz, one state sample per control period
    integration_step: 0.00025      # s, RK4, 4 steps per period
    initial_engine_speed: 100.0    # rad/s
    initial_vehicle_speed: 0.0     # m/s
    stop_time: 0.0                 # s of simulation time, 0 = run until stopped
    lockstep_timeout: 0.5          # s (wall) before an unanswered state is sent again
    command_timeout: 0.1           # s, stale commands -> clutch opens, engine idles
    safe_clutch_ramp: 2000.0       # N*m/s
    idle_speed: 80.0               # rad/s
    idle_gain: 2.0                 # N*m*s/rad
    publish_signals: true
