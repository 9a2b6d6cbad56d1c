# Parameters of the isolation_monitor nodes: every parameter, its default, its range and its meaning (SI units).
# Written by `python -m isolation_monitor.ros.paramfile` from the nodes' declarations.
# Use with `isolation-monitor up --params FILE`, `ros2 run isolation_monitor NODE --ros-args --params-file FILE`,
# the launch file (launch/isolation_monitor.launch.py), or bringup(params_file=FILE).
# Keys are `/**/<node name>`: they apply in any namespace (a plain `<node name>:` key would only match a node in
# the root namespace, and be silently ignored under `__ns:=/lab1`); `/**` applies to every node.
# Precedence: the nodes apply every --params-file and -p in the order given, the last mention winning (so
# `--params-file THIS_FILE -p payload_mass_kg:=1000.0` gives 1000.0); within one file a node key beats `/**`.
# Doubles must be written with a decimal point (3.0, not 3): ROS refuses an integer for a double parameter.
# Parameters marked (read-only) are fixed once the node runs; the others can be changed at run time
# (`ros2 param set`, or set_parameters), and are validated first: a bad value is refused with its reason.
# [low, high] is the range ROS enforces (`ros2 param describe` shows it).

/**:
  ros__parameters:
    # facility YAML file; empty: the bundled 350 t reference facility
    facility_file: ""
    # follow /clock instead of the system clock (every node; the simulator paces on the wall clock regardless and is
    # the clock source when its publish_clock is true)
    use_sim_time: false
    # configure and activate at start-up; false (default): wait for a lifecycle manager or launch file to drive the
    # transitions (up and bringup drive them themselves) (read-only)
    # autostart: false   (not pinned here: up and bringup set it true)

/**/rigid_body_model:
  ros__parameters:
    # added payload mass on the block, kg (0: none) [0, 1e+08]
    payload_mass_kg: 0.0
    # payload centre of gravity [x, y, z], m, facility frame
    payload_position_m: [0.0, 0.0, 0.0]
    # payload principal inertia about its own CG [Ixx, Iyy, Izz], kg·m² (0: point mass)
    payload_inertia_kgm2: [0.0, 0.0, 0.0]
    # topic of the predicted modes (Float64MultiArray, latched) (read-only)
    predicted_topic: "isolation_monitor/predicted_modes"

/**/modal_identifier:
  ros__parameters:
    # nominal accelerometer rate, Hz (stamps are aligned onto this grid) [0, 20000] (read-only)
    rate_hz: 200.0
    # identification window length, s of data [0, 86400] (read-only)
    window_s: 600.0
    # overlap of consecutive windows, fraction in [0, 0.95] [0, 0.95] (read-only)
    overlap: 0.5
    # data time to wait for a late or silent sensor before its samples count as missing (NaN), s [0, 600] (read-only)
    max_delay_s: 1.0
    # subscribe to sensors RELIABLE instead of sensor-data (best effort) (read-only)
    sensor_reliable: false
    # history depth of the sensor subscriptions (0: reader_buffer_s of samples) [0, 100000] (read-only)
    qos_depth: 0
    # with qos_depth 0: seconds of samples each sensor reader holds until the pump takes them, s [0.1, 60] (read-only)
    reader_buffer_s: 2.0
    # where identification runs: 'process' (own CPU, no GIL sharing) or 'thread' (read-only)
    worker: "process"
    # how often received samples are taken, decoded, aligned and handed on, s (at most reader_buffer_s / 4 unless
    # qos_depth is set) [0, 86400]
    pump_period_s: 0.1
    # rows arriving while this much data waits for identification are dropped and counted (the worker cannot keep up),
    # s [0, 86400]
    max_backlog_s: 120.0
    # a sensor with no message for this long (wall clock) is reported silent in the identifier status, s [0, 86400]
    silence_timeout_s: 2.0
    # windows and the shaker: 'tag' (assess all, tagged), 'skip_running' (ambient only) or 'only_running'
    shaker_policy: "tag"
    # shaker running state (std_msgs/Bool) (read-only)
    shaker_running_topic: "shaker/running"
    # shaker test phase (std_msgs/String) (read-only)
    shaker_phase_topic: "shaker/phase"
    # identified modes (Float64MultiArray, latched) (read-only)
    identified_topic: "isolation_monitor/identified_modes"
    # identified windows with data quality (String JSON, latched) (read-only)
    window_topic: "isolation_monitor/window"
    # where a simulator announces itself (std_msgs/String): windows are then tagged 'simulated' (read-only)
    sim_truth_topic: "isolation_monitor/sim_truth"
    # the identifier status (DiagnosticArray) (read-only)
    diagnostics_topic: "/diagnostics"

/**/deviation_monitor:
  ros__parameters:
    # frequency deviation |f_id - f_pred| / f_pred above which a mode is WARN, % [0, 100]
    frequency_warn_pct: 1.0
    # frequency deviation above which a mode is ERROR, % [0, 100]
    frequency_error_pct: 5.0
    # a frequency deviation counts only if it is also this many 1-sigma of the window's own estimate (0: off) [0, 100]
    frequency_sigma: 4.0
    # MAC (on sensor-point shapes) below which a mode is WARN [0, 1]
    mac_warn: 0.8
    # MAC below which a mode is ERROR [0, 1]
    mac_error: 0.5
    # the MAC limits hold for windows this long; a shorter window's 1 - MAC limits grow as this / its length (its
    # shapes scatter more), s (0: fixed limits)
    mac_window_s: 600.0
    # damping change |z_id - z_pred| / z_pred above which a mode is WARN, % (0: off) [0, 10000]
    damping_warn_pct: 100.0
    # damping change above which a mode is ERROR, % (0: off) [0, 10000]
    damping_error_pct: 0.0
    # a damping change counts only if it is also this many 1-sigma of the window's own estimate (0: off)
    damping_sigma: 4.0
    # level of a predicted mode not identified in a window: OK, WARN or ERROR
    missing_level: "WARN"
    # identified and predicted modes further apart than this are never paired, % [0, 100]
    pair_max_deviation_pct: 25.0
    # identified and predicted modes whose MAC is below this are never paired [0, 1]
    pair_min_mac: 0.3
    # a pole whose own-shape MAC is below pair_min_mac pairs with a close group's mode only within the group's
    # frequency span widened by this, % (0: the subspace MAC alone admits) [0, 100]
    pair_group_span_pct: 3.0
    # a pole pairs with a mode only within the frequencies one physical change of the block can reach, widened by this
    # (the model's own error), % [0, 100]
    pair_range_margin_pct: 5.0
    # share of a sensor's samples missing above which the sensor is WARN, % [0, 100]
    gap_warn_pct: 5.0
    # share of a sensor's samples missing above which the sensor is ERROR, % (a sensor rejected by identification is
    # always ERROR) [0, 100]
    gap_error_pct: 50.0
    # an identified mode above this means a bridged isolation, Hz (0: the facility's limit) [0, 10000]
    max_frequency_hz: 0.0
    # a mode above max_frequency_hz is ERROR only if its frequency uncertainty (1-sigma) is at most this, % (a vaguer
    # one: WARN; 0: always ERROR) [0, 100]
    bridge_max_std_pct: 3.0
    # predicted modes closer than this are graded on the shape subspace they span (their identified shapes may mix), %
    # (0: off) [0, 100]
    close_modes_pct: 3.0
    # no window for this long (node clock) turns every status STALE, s [0, 86400]
    stale_timeout_s: 900.0
    # period of /diagnostics publication (node clock), s [0, 86400]
    diagnostics_period_s: 1.0
    # period of the isolation_ok heartbeat (steady clock), s [0.05, 60] (read-only)
    interlock_period_s: 1.0
    # isolation_ok QoS deadline and liveliness lease: consumers treat the interlock as not OK when no message came for
    # this long, s (at least 2 periods) [0.1, 600] (read-only)
    interlock_deadline_s: 3.0
    # the interlock is false when the identifier's status or its newest sensor sample is older than this, s (0: not
    # watched, for a monitor fed windows only) [0, 3600]
    input_timeout_s: 2.0
    # whether windows of simulated data may set the interlock true (a simulation's own monitor); false: they make it
    # false
    accept_simulated: false
    # hardware_id of the statuses; empty: the facility name
    hardware_id: ""
    # what the diagnosis compares with: 'baseline' (learnt from the first 6 h of windows, for continuous monitoring)
    # or 'model' (the model itself: a validated model, simulation)
    diagnosis_reference: "baseline"
    # the diagnosis' alarm limits allow one false alarm per this many days of windows, days [0.001, 1e+06]
    false_alarm_days: 365.0
    # SQLite file of windows and diagnoses (created if missing, one per facility): the diagnosis resumes its baseline
    # and charts from it after a restart; empty: none (read-only)
    history_file: ""
    # identified windows (std_msgs/String JSON) (read-only)
    window_topic: "isolation_monitor/window"
    # predicted modes (Float64MultiArray) (read-only)
    predicted_topic: "isolation_monitor/predicted_modes"
    # interlock output (std_msgs/Bool, periodic, with deadline and liveliness) (read-only)
    isolation_ok_topic: "isolation_monitor/isolation_ok"
    # diagnostics output, and the identifier's status input (read-only)
    diagnostics_topic: "/diagnostics"

/**/simulator:
  ros__parameters:
    # accelerometer output rate, Hz [1, 5000]
    rate_hz: 200.0
    # speed-up over real time (10.0 = ten simulated seconds per wall second) [0.001, 1000]
    speed: 1.0
    # publish /clock (the simulated time line) for use_sim_time nodes (read-only)
    publish_clock: false
    # simulated time of the first sample when publish_clock is on, s [0, 4e+09]
    clock_start_s: 1000.0
    # random seed of the excitation and sensor noise [0, 2.14748e+09]
    seed: 0
    # stop publishing after this much simulated time, s (0: run until stopped) [0, 1e+09]
    duration_s: 0.0
    # fault specs as for `isolation-monitor simulate --fault`, e.g. ['S07:kz=0.6']
    # faults: ["S07:kz=0.6", "A3:dead"]   (empty by default)
    # sensors that publish nothing at all (an unplugged cable), e.g. ['A3']
    # mute: ["A3"]   (empty by default)
    # publish sensors RELIABLE (REP-2003: sensor publishers reliable, so both reliable and best-effort subscribers
    # match; false: the sensor-data best-effort QoS) (read-only)
    sensor_reliable: true
    # history depth of the sensor publishers (0: the profile's default) [0, 100000] (read-only)
    qos_depth: 0
    # simulated seconds computed ahead per step of the core simulator, s [0.01, 60]
    chunk_s: 0.5
    # where the simulator announces itself and its truth (latched std_msgs/String JSON) (read-only)
    sim_truth_topic: "isolation_monitor/sim_truth"
