# The boundary layer Phi of sat(s / Phi), from 0.01 to 10 rad/s (16 geometric steps), on the
# generic orbit (uncertain and nominal plant) and the UPO P1a (uncertain plant), AFSMC and SMC:
# the tracking error grows with Phi, the adaptive term removes part of it.
description: Tracking error and effort over the boundary layer Phi.
scenarios: [generic_orbit, paper_generic_orbit, upo_period1]
grid:
  boundary_layer: "0.01:10:16:log"
  fuzzy_enabled: [true, false]
duration: 20.0
