name: basic_two_plate
description: >-
  Paper III / VI.1, the basic two-plate model as reconstructed in clutch_plant/two_plate.py:
  J1 = J2 = 1 kg m^2, viscous 0.6, Coulomb 0.4, K = 2000 N m/rad. The input torque is not in
  the paper: 29.45 N m (the open-loop engine-torque command) puts the driver plate at its
  reported 32.5 rad/s.
duration: 15.0
plant:
  model: basic_two_plate
  control_rate: 100.0
  integration_step: 0.001
  initial_engine_speed: 0.0
  two_plate: {driver_inertia: 1.0, driven_inertia: 1.0, viscous: 0.6, coulomb: 0.4,
              stiffness: 2000.0}
controller:
  open_loop: {enabled: true, engine_torque: 29.45, clutch_torque: 0.0}
