# The paper's first case (Fig. 1): track the generic orbit phi_d = 2.3 sin(2 pi t) with the AFSMC,
# under model uncertainty. The controller knows the nominal table (PendulumParameters, the
# model.* defaults of docs/nodes.md); the true plant differs from it, and a disturbance p(t)
# acts that the controller's model does not contain:
#   - viscous damping zeta +30 % and dry friction mu +30 % (the magnetic damper and the bearing
#     are the least certain parts of the rig), lumped mass m +2 %;
#   - p(t) = 2.0 + 0.5 sin(0.5 t) rad/s^2, a slowly varying torque (e.g. a spring preload
#     offset), |p| <= 2.5 rad/s^2 = the controller's disturbance_bound P.
# Along the orbit the mismatch of f is at most about 1.6 rad/s^2 (< uncertainty_bound F = 3).
name: generic_orbit
description: >
  AFSMC tracking the generic orbit 2.3 sin(2 pi t) on a plant whose damping, friction and mass
  are off the nominal model, with a slowly varying disturbance torque.
plant:
  parameter_scale: {zeta: 1.3, mu: 1.3, m: 1.02}
  disturbance: {bias: 2.0, amplitude: 0.5, frequency: 0.5, phase: 0.0}
  initial_state: [0.0, 0.0]
controller:
  enabled: true
  nominal_parameters: {}
  settings: {fuzzy_enabled: true}
reference: {type: generic_orbit, amplitude: 2.3, frequency: 1.0}
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 20.0
