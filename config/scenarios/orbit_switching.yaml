# One run, three references: the generic orbit 2.3 sin(2 pi t) from t = 0, then the period-1 UPO
# P1a from t = 10 s, then the period-2 UPO P2a from t = 20 s, each switch a 2 s quintic blend
# (phi_d, phi_dot_d, phi_ddot_d continuous). Same uncertain plant as generic_orbit (see
# generic_orbit.yaml). The steady window is the last 5 s, on P2a after its transition.
name: orbit_switching
description: >
  AFSMC on the uncertain plant of generic_orbit, switched generic orbit -> UPO P1a (t = 10 s) ->
  UPO P2a (t = 20 s) with 2 s smooth transitions.
plant:
  parameter_scale: {zeta: 1.3, mu: 1.3, m: 1.02}
  disturbance: {bias: 2.0, amplitude: 0.5, frequency: 0.5, phase: 0.0}
  initial_state: [0.0, 0.0]
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true}
reference:
  type: switching
  transition: 2.0
  schedule:
    - {at: 0.0, reference: {type: generic_orbit, amplitude: 2.3, frequency: 1.0}}
    - {at: 10.0, reference: {type: upo, catalog: upo_catalog, orbit: P1a}}
    - {at: 20.0, reference: {type: upo, catalog: upo_catalog, orbit: P2a}}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 30.0
steady_window: [25.0, 30.0]
