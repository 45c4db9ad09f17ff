name: gamma_5
description: Paper VI.4.1, slip reference decay rate gamma = 5 1/s (otherwise the standard launch).
preset: paper   # the paper's controller (config/paper.yaml)
duration: 5.0
controller:
  slip_reference: {gamma: 5.0}
