# The paper's own conditions (nominal plant, p = 0) beside the shipped uncertain ones (zeta, mu
# + 30 %, m + 2 %, p(t) = 2 + 0.5 sin 0.5t), for the generic orbit and the UPOs P1a and P2a,
# AFSMC and SMC: one member each, 20 s.
description: Generic orbit and UPOs on the nominal and on the uncertain plant, AFSMC and SMC.
scenarios: [paper_generic_orbit, generic_orbit, paper_upo_period1, upo_period1, paper_upo_period2,
            upo_period2]
grid:
  fuzzy_enabled: [true, false]
duration: 20.0
