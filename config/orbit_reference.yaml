# Parameters of orbit_reference (the streamed reference windows), with their defaults.
# Use: ros2 run afsmc_pendulum orbit_reference --ros-args --params-file config/orbit_reference.yaml
# Generated from the node's PARAMETERS by `python -m pendulum_experiment.node_docs`;
# test/test_nodes.py checks that they agree.
/**:
  ros__parameters:
    # kind of reference streamed, one of generic_orbit, switching, upo
    reference_type: "generic_orbit"
    # amplitude A of the generic orbit phi_d = A sin(2 pi f t) [rad], range [-20.0, 20.0]
    amplitude: 2.3
    # frequency f of the generic orbit (> 0) [Hz], range [0.0, 20.0]
    frequency: 1.0
    # UPO catalog (a shipped name or a file) of reference_type upo
    catalog: "upo_catalog"
    # orbit of the catalog of reference_type upo
    orbit: "P1a"
    # the reference's options as a YAML mapping (e.g. a switching schedule); when set, they replace the typed options above
    options: ""
    # blend time of a live switch (> 0): setting any reference parameter above while the node runs switches to the new reference from the current time, phi_d and its derivatives continuous [s], range [0.0, 600.0]
    transition: 2.0
    # length of each streamed window (> 0, a whole multiple of sample_period, at most 100000 of them) [s], range [0.0, 60.0], read-only after start
    window: 1.0
    # ROS time between two windows (> 0) [s], range [0.0, 60.0], read-only after start
    publish_period: 0.1
    # time between two points of a window (> 0, whole nanoseconds) [s], range [0.0, 1.0], read-only after start
    sample_period: 0.001
    # joint the reference is for, read-only after start
    joint_name: "pendulum"
    # the first window waits until this many subscriptions have met the reference publisher (>= 0; a launcher that records the run counts its recorder), so that no window of the run goes unheard, range [0, inf], read-only after start
    wait_for_subscribers: 0
    # wall time without a /clock taken after which a /clock that went back is a restart, streamed from (> 0); until then one behind the newest is ignored and counted; more than the longest gap of the plant's /clock [s], range [0.0, 3600.0]
    clock_restart_after: 2.0
    # where the windows' time comes from: clock (the ROS clock: /clock with use_sim_time, else the system clock) or joint_states (the measurements' stamps, for a rig whose driver publishes no /clock), one of clock, joint_states, read-only after start
    time_source: "clock"
    # configure and activate the node as it starts (false: it starts unconfigured and waits for ros2 lifecycle set <node> configure, then activate), read-only after start
    autostart: true
