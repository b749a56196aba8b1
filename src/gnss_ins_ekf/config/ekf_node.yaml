# Parameters of ekf_node (gnss_ins_ekf.ekf_node; docs/ekf_node.md), every one with its default.
#   scripts/ros2run gnss_ins_ekf ekf_node --ros-args --params-file src/gnss_ins_ekf/config/ekf_node.yaml
# The filter block repeats config/ekf.yaml (the EkfConfig defaults); test_ekf_node_params checks that
# both files agree and that this file lists exactly the node's parameters.  SI units; body FRD,
# navigation NED inside the filter; the outputs are in map ENU / body FLU (docs/conventions.md).
/**:
  ros__parameters:
    # ---- filter IMU model -------------------------------------------------------------------------
    # grade name (navigation, tactical, mems) or grade-file path; the same grade for every error
    # class of an experiment (interfaces.md, "Filter tuning")
    grade: navigation
    # grade YAML file; when not empty it is used instead of grade
    grade_file: ''
    # Gauss-Markov correlation time [s] of the bias and scale-factor states (0 = the grade's value;
    # set it to the graft node's value when that one is overridden)
    correlation_time: 0.0
    # ---- filter (config/ekf.yaml) -----------------------------------------------------------------
    # lever arm IMU -> GNSS antenna [m], FRD; [] = from /tf_static: the transform from the IMU
    # messages' frame_id to the NavSatFix frame_id (REP-103: its translation is FLU), else 0 with a
    # warning once discovery_wait s passed after the first fix (5 x discovery_wait when /tf_static
    # has a publisher whose message has not arrived; fixes wait for the decision)
    lever_arm: []
    # nominal IMU rate [Hz]: the first sample's interval, and gap detection (an interval longer than
    # gap_factor / imu_rate is a gap: reported, propagated with its actual length)
    imu_rate: 200.0
    gap_factor: 1.5
    # covariance epochs [Hz] on the grid k / cov_rate, plus one at every fix (0: only at fixes)
    cov_rate: 10.0
    # 1-sigma of a fix [m, NED] when its NavSatFix covariance is unknown (type 0) or not positive
    gnss_sigma_ned: [0.02, 0.02, 0.04]
    # chi-square gate of the 3-dof normalised innovation (1.0 disables the gate)
    gate_probability: 0.9999
    # initial 1-sigma of position [m], velocity [m/s], attitude [rad] errors (NED axes); auto_level
    # uses the fix sigma, auto_vel_std and auto_att_std_deg instead
    init_pos_std: [0.05, 0.05, 0.05]
    init_vel_std: [0.01, 0.01, 0.01]
    init_att_std: [0.0001, 0.0001, 0.0005]
    # initial sigma of the sensor states = steady-state sigma of the grade times this factor
    init_sensor_std_scale: 1.0
    # ---- bad input (gnss_ins_ekf.ekf.BadInputConfig) ----------------------------------------------
    # IMU gap model: 1-sigma of half the change of the acceleration across a gap [m/s^2, N E D];
    # velocity [m/s] and level-attitude [rad] error sigma at the end of a 1-s gap (they grow as T^1.5)
    gap_accel_change: [0.8, 0.8, 0.1]
    gap_vel_sigma: 0.03
    gap_att_sigma: 0.001
    # after this many consecutive fixes rejected by the chi-square gate the next one is used with the
    # navigation covariance inflated to NIS 3 (a gate reset, counted; 0 = never)
    gate_reset_after: 5
    # run the RTS smoother at the end of the input and publish /ekf/smoothed
    smooth: true
    # ---- initial state ----------------------------------------------------------------------------
    # auto: reference if /reference/odometry has a publisher or a message, else parameters if
    # init_position is set, else auto_level | reference | parameters | auto_level
    init: auto
    # [lat_deg, lon_deg, h_m] of the IMU point at the first IMU sample (init parameters; [] = unset)
    init_position: []
    # initial NED velocity [m/s] (init parameters)
    init_velocity_ned: [0.0, 0.0, 0.0]
    # initial roll, pitch, yaw [deg] of the body FRD w.r.t. NED, yaw from north clockwise
    init_rpy_ned_deg: [0.0, 0.0, 0.0]
    # auto_level: seconds of IMU data (from the first sample, vehicle at rest) averaged for roll/pitch
    level_duration: 1.0
    # auto_level without IMU orientation: GNSS horizontal speed [m/s] between two consecutive fixes
    # at which their course gives the heading
    heading_min_speed: 3.0
    # auto_level initial sigmas: velocity [m/s]; roll, pitch, yaw [deg]
    auto_vel_std: 0.5
    auto_att_std_deg: [1.0, 1.0, 2.0]
    # ---- frames -----------------------------------------------------------------------------------
    # origin [lat_deg, lon_deg, h_m] of map when nobody publishes /datum ([] = the first valid fix)
    datum: []
    # child_frame_id of the outputs ('' = the frame_id of the IMU messages)
    child_frame_id: ''
    # frame_id of the output pose
    map_frame: map
    # ---- inputs and outputs -----------------------------------------------------------------------
    # also publish /ekf/fix (sensor_msgs/NavSatFix, the IMU point)
    publish_fix: true
    # live input (robot): no end-of-stream markers needed, IMU samples wait at most
    # max_gnss_latency [s, stamp time] for the GNSS stream; end after idle_timeout s without IMU
    # (0 = never: Ctrl-C, no smoothing)
    live: false
    max_gnss_latency: 0.5
    idle_timeout: 0.0
    # IMU subscription QoS: reliable (RELIABLE + KEEP_ALL, replay) | sensor_data (best effort, live)
    imu_qos: reliable
    # subscriptions of /ekf/odometry and /ekf/smoothed to wait for before publishing (0 for live)
    min_subscribers: 1
    # subscriptions of /ekf/fix to wait for
    min_subscribers_fix: 0
    # seconds after the first IMU message to wait for /datum and /reference/odometry publishers
    # before the auto choices fall back (init auto, datum)
    discovery_wait: 2.0
    # output messages converted per batch (live: every processed batch is published at once)
    publish_batch: 200
    # seconds to wait for subscribers / acknowledgements (0 = forever)
    wait_timeout: 0.0
    ack_timeout: 0.0
    # JSON file receiving counts, gaps, initial state, datum and timings ('' = off)
    summary_file: ''
    # paired GNSS decisions: write this filter's decision on every fix / use another filter's
    gnss_decisions_in: ''
    gnss_decisions_out: ''
    # seconds between progress log lines (0 = off)
    progress_period: 10.0
