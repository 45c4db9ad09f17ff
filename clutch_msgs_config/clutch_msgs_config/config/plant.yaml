# Plant node (clutch_plant): model, time, watchdog, faults, clutch and engine.
# Generated from clutch_msgs_config/params.py by `python -m clutch_msgs_config.params yaml DIR`;
# a test keeps it current (docs/parameters.md describes each parameter).
clutch_plant:
  ros__parameters:
    model: driveline
    two_plate:
      driver_inertia: 1.0  # kg*m^2
      driven_inertia: 1.0  # kg*m^2
      viscous: 0.6  # N*m*s/rad
      coulomb: 0.4  # N*m
      stiffness: 2000.0  # N*m/rad
    time_mode: realtime
    control_rate: 1000.0  # Hz
    integration_step: 0.00025  # s
    initial_engine_speed: 100.0  # rad/s
    initial_vehicle_speed: 0.0  # m/s
    stop_time: 0.0  # s
    lockstep_timeout: 0.5  # s
    command_timeout: 0.1  # s
    safe_clutch_ramp: 2000.0  # N*m/s
    idle_speed: 80.0  # rad/s
    idle_gain: 2.0  # N*m*s/rad
    wait_for_subscribers: 0
    wait_for_recorder: false
    record_lead_max: 500
    faults:
      noise:
        engine_speed: 0.0  # rad/s
        clutch_speed: 0.0  # rad/s
        wheel_speed: 0.0  # rad/s
      sensor_delay: 0.0  # s
      drop_rate: 0.0
      frozen: false
      seed: 0
      actuator_lag: 0.0  # s
      actuator_offset:
        engine: 0.0  # N*m
        clutch: 0.0  # N*m
      engine_torque_error: 0.0
      friction_error: 0.0
    clutch:
      mu_kinetic: 0.35
      stribeck_speed: 0.0  # rad/s
      friction_slope: 0.0  # s/rad
      fade_coefficient: 0.0  # 1/K
      reference_temperature: 20.0  # degC
      thermal_capacity: 3000.0  # J/K
      thermal_resistance: 0.2  # K/W
      ambient_temperature: 20.0  # degC
      initial_temperature: 20.0  # degC
      actuator_lag: 0.0  # s
      actuator_rise_rate: 0.0  # N*m/s
      actuator_fall_rate: 0.0  # N*m/s
    engine:
      torque_lag: 0.0  # s
    publish_signals: true
    signal_rate: 100.0  # Hz
