name: gamma_2
description: Paper VI.4.1, slip reference decay rate gamma = 2 1/s (otherwise the standard launch).
duration: 5.0
controller:
  slip_reference: {gamma: 2.0}
