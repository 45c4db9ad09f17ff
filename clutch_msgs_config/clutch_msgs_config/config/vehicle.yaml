# Vehicle and driveline of the rig (SPEC 2 defaults) for every node (/**): the plant
# simulates it, the controller uses it as its model (J_1, T_L, limits).
# Generated from clutch_msgs_config/params.py by `python -m clutch_msgs_config.params yaml DIR`;
# a test keeps it current (docs/parameters.md describes each parameter).
/**:
  ros__parameters:
    vehicle:
      engine_inertia: 0.2  # kg*m^2
      clutch_inertia: 0.01  # kg*m^2
      gearbox_inertia: 0.01  # kg*m^2
      engine_damping: 0.03  # N*m*s/rad
      damper_stiffness: 1000.0  # N*m/rad
      damper_damping: 1.0  # N*m*s/rad
      gear_ratios: [3.5, 2.1, 1.4, 1.0, 0.8]
      final_drive: 3.9
      gear: 1
      driveshaft_stiffness: 8000.0  # N*m/rad
      driveshaft_damping: 50.0  # N*m*s/rad
      mass: 1200.0  # kg
      wheel_radius: 0.3  # m
      wheel_inertia: 4.0  # kg*m^2
      rolling_resistance: 0.013
      drag_area: 0.7  # m^2
      air_density: 1.2  # kg/m^3
      road_grade: 0.0  # rad
      rolling_speed_band: 0.01  # m/s
      friction_ratio: 1.2
      stick_band: 0.1  # rad/s
      clutch_torque_max: 400.0  # N*m
      engine_torque_max: 150.0  # N*m
      engine_torque_min: 0.0  # N*m
      engine_stall_speed: 50.0  # rad/s
