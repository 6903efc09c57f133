# Parameters of afsmc_controller (the AFSMC law, Eqs. 3, 4, 6 and the adaptation law), with their defaults.
# Use: ros2 run afsmc_pendulum afsmc_controller --ros-args --params-file config/afsmc_controller.yaml
# Generated from the node's PARAMETERS by `python -m pendulum_experiment.node_docs`;
# test/test_nodes.py checks that they agree.
/**:
  ros__parameters:
    # lambda of the sliding variable s = e_dot + lambda e (> 0) [1/s], range [0.0, 10000.0]
    surface_slope: 10.0
    # eta of the sliding condition 1/2 d(s^2)/dt <= -eta |s| (Eq. 5) (> 0) [rad/s^2], range [0.0, 10000.0]
    reaching_rate: 0.5
    # gamma of the adaptation law dP_hat/dt = gamma s Psi(s) (> 0) [1/s], range [0.0, 10000.0]
    adaptation_rate: 1.0
    # H, bound of h_hat/h in [1/H, H], range [1.0, 100.0]
    gain_margin: 1.0
    # thickness of the saturation sat(s / boundary_layer) (> 0) [rad/s], range [0.0, 1000.0]
    boundary_layer: 1.0
    # F of |f_hat - f| <= F (Assumption 1) [rad/s^2], range [0.0, 10000.0]
    uncertainty_bound: 3.0
    # P of |p| <= P (Assumption 3) [rad/s^2], range [0.0, 10000.0]
    disturbance_bound: 2.5
    # centres of the fuzzy sets over s (at least 2, strictly increasing, each within +-1000 rad/s) [rad/s]
    centres: [-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0]
    # bound of each |P_hat_r| (> 0) [rad/s^2], range [0.0, 10000.0]
    projection_bound: 20.0
    # false gives the baseline SMC (p_hat = 0, no adaptation)
    fuzzy_enabled: true
    # step of the adaptation law's integration, at most half of watchdog_timeout (> 0) [s], range [0.0, 1.0]
    control_period: 0.001
    # range of the command, |delta_l| <= output_limit (> 0) [m], range [0.0, inf]
    output_limit: 1.0
    # bound of |d delta_l / dt| (0: no rate limit) [m/s], range [0.0, 1000.0]
    output_rate_limit: 0.0
    # bandwidth of the rate observer used when a measurement has no velocity (estimation.VelocityObserver), times control_period < 1 (> 0) [rad/s], range [0.0, 100000.0]
    observer_bandwidth: 100.0
    nominal:
      # nominal distance from the motor axis to the string attachment (Eq. 1), for f_hat and h_hat (> 0) [m], range [0.0, inf], read-only after start
      a: 0.16
      # nominal length of the motor crank (Eq. 1), for f_hat and h_hat (> 0) [m], range [0.0, inf], read-only after start
      b: 0.06
      # nominal diameter of the pulley (Eq. 1), for f_hat and h_hat (> 0) [m], range [0.0, inf], read-only after start
      d: 0.048
      # nominal diameter of the disc (Eq. 1), for f_hat and h_hat (> 0) [m], range [0.0, inf], read-only after start
      D: 0.095
      # nominal lumped mass on the disc (Eq. 1), for f_hat and h_hat (> 0) [kg], range [0.0, inf], read-only after start
      m: 0.0147
      # nominal moment of inertia of the disc (Eq. 1), for f_hat and h_hat (> 0) [kg m^2], range [0.0, inf], read-only after start
      I: 0.0001738
      # nominal stiffness of each spring (Eq. 1), for f_hat and h_hat (> 0) [N/m], range [0.0, inf], read-only after start
      k: 2.47
      # nominal viscous damping coefficient (Eq. 1), for f_hat and h_hat [kg m^2/s], range [0.0, inf], read-only after start
      zeta: 2.368e-05
      # nominal dry-friction torque (Eq. 1), for f_hat and h_hat [N m], range [0.0, inf], read-only after start
      mu: 0.0001272
      # nominal gravitational acceleration (Eq. 1), for f_hat and h_hat (> 0) [m/s^2], range [0.0, inf], read-only after start
      g: 9.81
      # nominal forcing frequency of the motor (Eq. 1), for f_hat and h_hat [rad/s], range [0.0, inf], read-only after start
      omega: 5.61
    # joint measured in joint_states, read-only after start
    joint_name: "pendulum"
    # actuator named in command, read-only after start
    actuator_name: "string_actuator"
    # QoS reliability of the joint_states subscription: best_effort matches every publisher (a driver's sensor-data QoS too) but a reliable writer then never re-sends a lost sample; reliable matches reliable publishers only and loses none (a lockstep simulation: bringup sets it), one of best_effort, reliable, read-only after start
    joint_states_reliability: "best_effort"
    # no measurement is answered until this many subscriptions have met command (>= 0; the plant's, and a launcher's recorders), so that no command of the run goes unheard (the plant re-sends its first sample until it is answered), range [0, 100], read-only after start
    wait_for_command_subscribers: 0
    # likewise for controller_state (>= 0; a launcher that records the run counts its recorders), range [0, 100], read-only after start
    wait_for_state_subscribers: 0
    # longest wall (steady-clock) time without an answered measurement before delta_l = 0 is commanded at the control rate and the state is stale (at least 2 control periods; checked every tenth of it); also how long a silent joint_states publisher keeps its latch, and how far ahead of the last sample a stamp may be on one time base [s], range [0.01, 30.0], read-only after start
    watchdog_timeout: 0.05
    # a reference window with |phi_d| beyond this is rejected (> 0) [rad], range [0.0, inf], read-only after start
    reference_phi_bound: 100.0
    # a reference window with |phi_dot_d| beyond this is rejected (> 0) [rad/s], range [0.0, inf], read-only after start
    reference_phi_dot_bound: 1000.0
    # a reference window with |phi_ddot_d| beyond this is rejected (> 0) [rad/s^2], range [0.0, inf], read-only after start
    reference_phi_ddot_bound: 100000.0
    # SCHED_FIFO priority of every thread of the process (1..99; 0: normal scheduling); needs CAP_SYS_NICE, else a warning, range [0, 99], read-only after start
    realtime_priority: 0
    # CPU (0-based) that every thread of the process is pinned to (-1: any); plant and controller on one CPU spare a 1 kHz loop the cross-CPU wake-ups, range [-1, 4095], read-only after start
    pin_cpu: -1
    # limit on every CPU's wake-up latency that the process holds while it runs (Linux CPU latency QoS, /dev/cpu_dma_latency; 0: idle CPUs poll instead of sleeping, which spares a 1 kHz loop the wake-ups of a halted CPU; -1: the machine's power management as it is); needs write access to the device, else a warning [us], range [-1, 1000000], read-only after start
    cpu_latency: -1
    # configure and activate the node as it starts (false: it starts unconfigured and waits for ros2 lifecycle set <node> configure, then activate), read-only after start
    autostart: true
