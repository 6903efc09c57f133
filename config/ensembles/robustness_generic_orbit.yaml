# Robustness map of the generic orbit: the true plant's viscous damping zeta and dry friction mu
# each from half to twice the controller's model (64 x 64 geometric grid; the scenario's m + 2 %
# and p(t) = 2 + 0.5 sin 0.5t stay), AFSMC beside SMC (the same law without its fuzzy term):
# 8192 members of 20 s.
description: AFSMC against SMC over zeta and mu scales 0.5 to 2 on the generic orbit.
scenarios: [generic_orbit]
grid:
  zeta_scale: "0.5:2:64:log"
  mu_scale: "0.5:2:64:log"
  fuzzy_enabled: [true, false]
duration: 20.0
metric: rms_tracking_error
threshold: 0.05
