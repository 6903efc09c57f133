# The generic orbit against the UPO P1a through the rig's +-30 mm actuator (rig_actuator_*), beside
# both without it, on 128 random plants each: zeta and mu scales log-uniform from 0.5 to 2 (the
# same draws for every scenario), AFSMC, 20 s.
description: Generic orbit and UPO under the rig's +-30 mm actuator, over random plants.
scenarios: [generic_orbit, upo_period1, rig_actuator_generic_orbit, rig_actuator_upo_period1]
random:
  zeta_scale: "loguniform:0.5:2"
  mu_scale: "loguniform:0.5:2"
draws: 128
seed: 1
duration: 20.0
