# Where the generic orbit's tracking breaks down: zeta and mu scales each from a tenth to ten times
# the controller's model (32 x 32 geometric grid; the scenario's m + 2 % and p(t) stay), AFSMC
# beside SMC: 2048 members of 20 s. With F = 3 rad/s^2 the law's bounds no longer cover a damping
# or friction mismatch of several times the nominal value.
description: AFSMC against SMC over zeta and mu scales 0.1 to 10 on the generic orbit.
scenarios: [generic_orbit]
grid:
  zeta_scale: "0.1:10:32:log"
  mu_scale: "0.1:10:32:log"
  fuzzy_enabled: [true, false]
duration: 20.0
metric: rms_tracking_error
threshold: 0.05
