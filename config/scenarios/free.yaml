# The uncontrolled chaotic pendulum: the nominal plant, no controller, no disturbance, released at
# rest from phi = 0 at t = 0 and driven by the motor at omega = 5.61 rad/s. RK4 step 1e-4 s.
name: free
description: Uncontrolled pendulum at omega = 5.61 rad/s (chaotic response), from rest.
plant:
  initial_state: [0.0, 0.0]
controller:
  enabled: false
reference: null
timing: {control_period: 0.001, substeps: 10, t0: 0.0}
duration: 60.0
