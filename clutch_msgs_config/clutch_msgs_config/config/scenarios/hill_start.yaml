name: hill_start
description: >-
  A standing start on a 12 % gradient (0.12 rad, the repeat-restart test of commercial clutch
  validation, e.g. SAE 2026-26-0434) with the realistic clutch and engine of the realistic
  scenario: friction falling with slip speed
  (Stribeck term and a slight negative slope) and with plate temperature, the lumped plate
  temperature, an engine torque lag and a lagged, rate-limited clutch actuator. The
  controller keeps its belief mu_k = 0.35 and its ideal-actuator model. Values and sources:
  comments below and docs/model.md.
duration: 4.0
vehicle:
  road_grade: 0.12              # rad
plant:
  clutch:
    # organic dry facings: mu 0.3-0.4; 0.35 is the design value the controller believes
    mu_kinetic: 0.35
    # mu falls with slip speed and with contact temperature (pin-on-disc measurements of
    # dry clutch linings: Humphrey et al., "Clutch lining frictional characteristics under
    # thermal tribodynamic conditions", PMC 2016; "Integrated thermal and dynamic analysis of
    # dry automotive clutch linings", Appl. Sci. 9(20) 4287, 2019, doi:10.3390/app9204287).
    # Our shape and values: the static mu_s = 1.2 mu_k
    # (vehicle.friction_ratio) decays to mu_k over ~10 rad/s (~1 m/s at 0.1 m mean radius),
    # then -0.0003 per rad/s (-9 % at 100 rad/s)
    stribeck_speed: 10.0          # rad/s
    friction_slope: -0.0003       # s/rad
    # fade: linear -10 % per 100 K (our choice) below the 250-300 degC where the phenolic
    # resin decomposes and mu drops sharply ("Simulation of engagement control in automotive
    # dry-clutch and temperature field analysis ..."; that drop is not modelled)
    fade_coefficient: -0.001      # 1/K
    reference_temperature: 40.0   # degC: the controller's mu holds at the start
    ambient_temperature: 40.0     # degC: bell housing air of a warm car
    initial_temperature: 40.0     # degC
    # C_th: pressure plate (~4 kg) and flywheel face (~2 kg) of cast iron, ~500 J/(kg K);
    # R_th: natural convection in the bell housing, h*A ~5 W/K, cool-down time 600 s
    thermal_capacity: 3000.0      # J/K
    thermal_resistance: 0.2       # K/W
    # hydraulic clutch actuator: 20 ms time constant (~8 Hz bandwidth), strokes 0 -> 400 N m
    # in 0.4 s and releases twice as fast (our choice for an electro-hydraulic AMT actuator)
    actuator_lag: 0.02            # s
    actuator_rise_rate: 1000.0    # N*m/s
    actuator_fall_rate: 2000.0    # N*m/s
  engine:
    # intake manifold filling, mean-value model tau = 4 pi V_m / (V_d omega_e eta_v)
    # (Guzzella & Onder, Introduction to Modeling and Control of IC Engine Systems, 2010):
    # 0.047 s for V_m = 0.3 V_d, eta_v = 0.8 at 100 rad/s
    torque_lag: 0.05              # s
controller:
  friction_belief:
    # the controller is told the lining's curve (mu_s/mu_k is vehicle.friction_ratio, shared):
    # it compensates its clutch command for it (docs/controllers.md, "Friction compensation")
    stribeck_speed: 10.0          # rad/s, the plant's clutch.stribeck_speed
