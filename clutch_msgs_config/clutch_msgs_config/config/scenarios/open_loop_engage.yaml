name: open_loop_engage
description: >-
  Paper VI.2, Karnopp model in open loop: constant engine torque and a moderate constant clutch
  torque; the clutch engages slowly and the engine survives.
duration: 3.0
open_loop: {engine_torque: 60.0, clutch_torque: 50.0}
