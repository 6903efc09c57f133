# Parameters of pendulum_sim (the simulated pendulum, Eq. 1), with their defaults.
# Use: ros2 run afsmc_pendulum pendulum_sim --ros-args --params-file config/pendulum_sim.yaml
# Generated from the node's PARAMETERS by `python -m pendulum_experiment.node_docs`;
# test/test_nodes.py checks that they agree.
/**:
  ros__parameters:
    # how the plant is stepped, one of lockstep, realtime, read-only after start
    mode: "lockstep"
    # time between two samples, in whole nanoseconds (> 0) [s], range [0.0, inf], read-only after start
    control_period: 0.001
    # RK4 steps per control period, range [1, inf], read-only after start
    substeps: 10
    # time of the first sample [s], range [0.0, inf], read-only after start
    t0: 0.0
    # initial state [phi, phi_dot] [rad, rad/s], read-only after start
    initial_state: [0.0, 0.0]
    model:
      # true distance from the motor axis to the string attachment, Eq. 1 (> 0) [m], range [0.0, inf], read-only after start
      a: 0.16
      # true length of the motor crank, Eq. 1 (> 0) [m], range [0.0, inf], read-only after start
      b: 0.06
      # true diameter of the pulley, Eq. 1 (> 0) [m], range [0.0, inf], read-only after start
      d: 0.048
      # true diameter of the disc, Eq. 1 (> 0) [m], range [0.0, inf], read-only after start
      D: 0.095
      # true lumped mass on the disc, Eq. 1 (> 0) [kg], range [0.0, inf], read-only after start
      m: 0.0147
      # true moment of inertia of the disc, Eq. 1 (> 0) [kg m^2], range [0.0, inf], read-only after start
      I: 0.0001738
      # true stiffness of each spring, Eq. 1 (> 0) [N/m], range [0.0, inf], read-only after start
      k: 2.47
      # true viscous damping coefficient, Eq. 1 [kg m^2/s], range [0.0, inf], read-only after start
      zeta: 2.368e-05
      # true dry-friction torque, Eq. 1 [N m], range [0.0, inf], read-only after start
      mu: 0.0001272
      # true gravitational acceleration, Eq. 1 (> 0) [m/s^2], range [0.0, inf], read-only after start
      g: 9.81
      # true forcing frequency of the motor, Eq. 1 [rad/s], range [0.0, inf], read-only after start
      omega: 5.61
    disturbance:
      # constant part of p(t) = bias + amplitude sin(frequency t + phase) [rad/s^2], range [-10000.0, 10000.0]
      bias: 0.0
      # amplitude of the sinusoidal part of p(t) [rad/s^2], range [-10000.0, 10000.0]
      amplitude: 0.0
      # angular frequency of the sinusoidal part of p(t) [rad/s], range [0.0, 10000.0]
      frequency: 0.0
      # phase of the sinusoidal part of p(t) [rad]
      phase: 0.0
    sensor:
      # encoder resolution: counts per revolution (2 pi rad) the angle is rounded to (0: not quantised), range [0, inf], read-only after start
      counts_per_revolution: 0
      # standard deviation of the Gaussian noise on the measured angle [rad], range [0.0, inf], read-only after start
      angle_noise: 0.0
      # standard deviation of the Gaussian noise on the measured rate [rad/s], range [0.0, inf], read-only after start
      rate_noise: 0.0
      # measurement delay in whole control periods (the sample published at t_k was taken at t_k-d and is stamped t_k-d), range [0, 10000], read-only after start
      delay_periods: 0
      # measure the angle only: joint_states carries an empty velocity array, read-only after start
      angle_only: false
      # seed of the measurement-noise generator, range [0, inf], read-only after start
      seed: 0
    actuator:
      # |delta_l| the string actuator reaches (0: unlimited) [m], range [0.0, inf], read-only after start
      range_limit: 0.0
      # |d delta_l / dt| the string actuator reaches (0: unlimited) [m/s], range [0.0, inf], read-only after start
      rate_limit: 0.0
      # first-order lag of the string actuator (0: none) [s], range [0.0, inf], read-only after start
      time_constant: 0.0
    # the run starts (the first command is taken) only once this many subscriptions have met joint_states (>= 0; a launcher that records the run counts its recorders), so that no sample of the run goes unheard, range [0, inf], read-only after start
    wait_for_subscribers: 0
    # also publish the true state on true_state at every sample (simulation only), read-only after start
    publish_true_state: false
    # with publish_true_state, the run starts only once this many subscriptions have also met true_state (>= 0), range [0, inf], read-only after start
    wait_for_true_state_subscribers: 0
    # wall time to wait for the command of a sample before holding the last one (> 0) [s], range [0.0, 3600.0]
    lockstep_timeout: 1.0
    # lockstep pacing: sim seconds per wall second (0: as fast as possible), range [0.0, 1000.0]
    real_time_factor: 0.0
    # sim time after which the plant stops stepping and idles (0: forever) [s], range [0.0, inf]
    duration: 0.0
    # sim time between two /clock messages (0: at every sample; the samples' own stamps never depend on it) [s], range [0.0, 3600.0]
    clock_period: 0.0
    # joint named in joint_states, read-only after start
    joint_name: "pendulum"
    # actuator whose command is applied, read-only after start
    actuator_name: "string_actuator"
    # SCHED_FIFO priority of every thread of the process (1..99; 0: normal scheduling); needs CAP_SYS_NICE, else a warning, range [0, 99], read-only after start
    realtime_priority: 0
    # CPU (0-based) that every thread of the process is pinned to (-1: any); plant and controller on one CPU spare a 1 kHz loop the cross-CPU wake-ups, range [-1, 4095], read-only after start
    pin_cpu: -1
    # limit on every CPU's wake-up latency that the process holds while it runs (Linux CPU latency QoS, /dev/cpu_dma_latency; 0: idle CPUs poll instead of sleeping, which spares a 1 kHz loop the wake-ups of a halted CPU; -1: the machine's power management as it is); needs write access to the device, else a warning [us], range [-1, 1000000], read-only after start
    cpu_latency: -1
    # configure and activate the node as it starts (false: it starts unconfigured and waits for ros2 lifecycle set <node> configure, then activate), read-only after start
    autostart: true
