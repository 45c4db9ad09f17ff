name: open_loop_stall
description: >-
  Paper VI.2, Karnopp model in open loop: the same engine torque with too large a clutch torque;
  the engine speed collapses and the engine stalls (the plant reports it).
duration: 3.0
open_loop: {engine_torque: 60.0, clutch_torque: 150.0}
