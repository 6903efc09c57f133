# The paper's own conditions for its first case (Fig. 1): the generic orbit phi_d = 2.3 sin(2 pi t)
# tracked by the AFSMC on the nominal plant (the true plant is the controller's model, the table
# of pendulum_sim/model.py) with no disturbance, p = 0. The controller's settings are the defaults
# (lambda = 10, eta = 0.5, gamma = 1 as the adaptation rate, H = 1, Phi = 1, F = 3, P = 2.5).
# Compare generic_orbit: the same on the uncertain plant.
name: paper_generic_orbit
description: >
  AFSMC tracking the generic orbit 2.3 sin(2 pi t) on the nominal plant with no disturbance (the
  paper's own simulation conditions).
plant:
  parameter_scale: {}
  disturbance: {bias: 0.0, amplitude: 0.0, frequency: 0.0, phase: 0.0}
  initial_state: [0.0, 0.0]
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true}
reference: {type: generic_orbit, amplitude: 2.3, frequency: 1.0}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 20.0
