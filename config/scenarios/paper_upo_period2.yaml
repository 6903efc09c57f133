# The period-2 UPO P2a of the shipped catalog stabilised by the AFSMC on the nominal plant with no
# disturbance (p = 0), starting at the orbit's section point at t = 0. Compare upo_period2.
name: paper_upo_period2
description: >
  AFSMC stabilising the period-2 UPO P2a on the nominal plant with no disturbance.
plant:
  parameter_scale: {}
  disturbance: {bias: 0.0, amplitude: 0.0, frequency: 0.0, phase: 0.0}
  initial_state: [2.1043995477161674, -2.0185316025096647]   # P2a's section point at t = 0
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true}
reference: {type: upo, catalog: upo_catalog, orbit: P2a}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 20.0
