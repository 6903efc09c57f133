# The period-1 UPO P1a on the uncertain plant of generic_orbit, through the rig's string actuator
# (+-30 mm, 0.5 m/s, 2 ms lag; the controller's output limited the same), ideal sensing: what
# rig_rehearsal runs without its encoder, noise and delay. Compare rig_actuator_generic_orbit.
name: rig_actuator_upo_period1
description: >
  AFSMC stabilising the UPO P1a through the rig's +-30 mm, 0.5 m/s, 2 ms-lag actuator (uncertain
  plant, ideal sensing).
plant:
  parameter_scale: {zeta: 1.3, mu: 1.3, m: 1.02}
  disturbance: {bias: 2.0, amplitude: 0.5, frequency: 0.5, phase: 0.0}
  initial_state: [3.361143251301116, -1.1435103633601666]   # P1a's section point at t = 0
  actuator: {range_limit: 0.03, rate_limit: 0.5, time_constant: 0.002}
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true, output_limit: 0.03, output_rate_limit: 0.5}
reference: {type: upo, catalog: upo_catalog, orbit: P1a}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 20.0
