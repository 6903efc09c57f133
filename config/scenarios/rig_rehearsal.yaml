# Dress rehearsal for the real rig: the period-1 UPO P1a on the uncertain plant of generic_orbit,
# measured and actuated the way the rig does it (docs/rig.md):
#   - sensor: the rotary motion sensor's 1440 counts per revolution (4.4 mrad per count), angle
#     only (no rate: the controller's observer estimates it), 0.5 mrad of angle noise, one
#     control period (1 ms) of measurement delay;
#   - actuator: the string actuator reaches +-30 mm at up to 0.5 m/s, with a 2 ms lag;
#   - controller: output limited to the same range and rate (anti-windup freezes the adaptation
#     while the output is limited).
name: rig_rehearsal
description: >
  Period-1 UPO on the uncertain plant with a 1440-count angle-only encoder, 1 ms delay, noise and a
  range-, rate- and lag-limited actuator.
plant:
  parameter_scale: {zeta: 1.3, mu: 1.3, m: 1.02}
  disturbance: {bias: 2.0, amplitude: 0.5, frequency: 0.5, phase: 0.0}
  initial_state: [3.361143251301116, -1.1435103633601666]   # P1a's section point at t = 0
  sensor: {counts_per_revolution: 1440, angle_noise: 0.0005, rate_noise: 0.0, delay_periods: 1,
           angle_only: true, seed: 1}
  actuator: {range_limit: 0.03, rate_limit: 0.5, time_constant: 0.002}
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true, output_limit: 0.03, output_rate_limit: 0.5}
reference: {type: upo, catalog: upo_catalog, orbit: P1a}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 30.0
