# The paper's own conditions for its second case (Fig. 2): the period-1 UPO P1a of the shipped
# catalog stabilised by the AFSMC on the nominal plant with no disturbance (p = 0), starting at
# the orbit's section point at t = 0. Compare upo_period1: the same on the uncertain plant.
name: paper_upo_period1
description: >
  AFSMC stabilising the period-1 UPO P1a on the nominal plant with no disturbance (the paper's own
  simulation conditions).
plant:
  parameter_scale: {}
  disturbance: {bias: 0.0, amplitude: 0.0, frequency: 0.0, phase: 0.0}
  initial_state: [3.361143251301116, -1.1435103633601666]   # P1a's section point at t = 0
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true}
reference: {type: upo, catalog: upo_catalog, orbit: P1a}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 20.0
