# The paper's second case (Fig. 2): stabilise a period-1 UPO of the chaotic attractor with the AFSMC,
# on the same uncertain plant as generic_orbit (see generic_orbit.yaml for the mismatch and p(t)).
# The reference is orbit P1a of the shipped catalog config/upo_catalog.yaml (least unstable
# period-1 orbit, multipliers -0.259 and -3.16), phase-locked to the forcing: at t = 0, the
# section time (section phase 0), it is at its section point. The pendulum starts there too.
name: upo_period1
description: >
  AFSMC stabilising the period-1 UPO P1a of the uncontrolled pendulum's chaotic attractor, on the
  uncertain plant of generic_orbit.
plant:
  parameter_scale: {zeta: 1.3, mu: 1.3, m: 1.02}
  disturbance: {bias: 2.0, amplitude: 0.5, frequency: 0.5, phase: 0.0}
  initial_state: [3.361143251301116, -1.1435103633601666]   # P1a's section point at t = 0
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true}
reference: {type: upo, catalog: upo_catalog, orbit: P1a}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 20.0
