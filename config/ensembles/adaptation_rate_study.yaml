# The adaptation rate gamma of dP_hat/dt = gamma s Psi(s) (the paper's gamma = 1.0, read as this
# rate) from 0.1 to 1000 1/s, on the generic orbit (uncertain and nominal plant) and the UPO P1a,
# AFSMC; Phi = 1 as shipped.
description: Tracking error over the adaptation rate gamma.
scenarios: [generic_orbit, paper_generic_orbit, upo_period1]
grid:
  adaptation_rate: "0.1:1000:9:log"
duration: 20.0
