# Baseline for generic_orbit: the same uncertain plant, disturbance and reference, and the same
# law with the adaptive fuzzy term off (p_hat = 0, no adaptation): a sliding mode controller with
# a boundary layer. See generic_orbit.yaml for the mismatch and the disturbance.
name: generic_orbit_smc
description: >
  SMC (the AFSMC law with its fuzzy term off) tracking the generic orbit 2.3 sin(2 pi t) on the
  uncertain plant of generic_orbit.
plant:
  parameter_scale: {zeta: 1.3, mu: 1.3, m: 1.02}
  disturbance: {bias: 2.0, amplitude: 0.5, frequency: 0.5, phase: 0.0}
  initial_state: [0.0, 0.0]
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: false}
reference: {type: generic_orbit, amplitude: 2.3, frequency: 1.0}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 20.0
