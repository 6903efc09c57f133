# Stabilise the period-2 UPO P2a of the shipped catalog (multipliers -7.16 and -0.094), on the same
# uncertain plant as generic_orbit (see generic_orbit.yaml for the mismatch and p(t)). The orbit is
# phase-locked to the forcing and at its section point at t = 0; the pendulum starts there.
name: upo_period2
description: >
  AFSMC stabilising the period-2 UPO P2a of the uncontrolled pendulum's chaotic attractor, on the
  uncertain plant of generic_orbit.
plant:
  parameter_scale: {zeta: 1.3, mu: 1.3, m: 1.02}
  disturbance: {bias: 2.0, amplitude: 0.5, frequency: 0.5, phase: 0.0}
  initial_state: [2.1043995477161674, -2.0185316025096647]   # P2a's section point at t = 0
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true}
reference: {type: upo, catalog: upo_catalog, orbit: P2a}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 20.0
