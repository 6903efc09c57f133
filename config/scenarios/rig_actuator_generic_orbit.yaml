# The generic orbit on the uncertain plant of generic_orbit, commanded through the rig's string
# actuator as rig_rehearsal models it: it reaches +-30 mm at up to 0.5 m/s with a 2 ms lag, and the
# controller's output is limited to the same range and rate (anti-windup freezes the adaptation
# while it is limited). Sensing is ideal, so the actuator alone differs from generic_orbit.
# The orbit needs delta_l up to about 440 mm (90 mm rms): out of the actuator's reach.
name: rig_actuator_generic_orbit
description: >
  AFSMC on the generic orbit through the rig's +-30 mm, 0.5 m/s, 2 ms-lag actuator (uncertain plant,
  ideal sensing).
plant:
  parameter_scale: {zeta: 1.3, mu: 1.3, m: 1.02}
  disturbance: {bias: 2.0, amplitude: 0.5, frequency: 0.5, phase: 0.0}
  initial_state: [0.0, 0.0]
  actuator: {range_limit: 0.03, rate_limit: 0.5, time_constant: 0.002}
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true, output_limit: 0.03, output_rate_limit: 0.5}
reference: {type: generic_orbit, amplitude: 2.3, frequency: 1.0}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 20.0
