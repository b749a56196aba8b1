# Default parameters of the 21-state GNSS/INS EKF (gnss_ins_ekf.ekf.EkfConfig; the ekf_node reads
# this file).  SI units; body frame FRD, navigation frame NED (docs/conventions.md).  Every key
# except `grade` and `smooth` is a field of EkfConfig; test_ekf_config checks that this file equals
# the dataclass defaults.
/**:
  ros__parameters:
    # IMU error model used as the filter's process noise and the sensor states' initial sigma:
    # a grade name (navigation, tactical, mems) or a grade-file path, resolved by the node.  The
    # same grade is used for every error class of an experiment (interfaces.md, "Filter tuning").
    grade: navigation
    # lever arm IMU -> GNSS antenna [m], FRD (KF-GINS data set: [0.136, -0.301, -0.184])
    lever_arm: [0.0, 0.0, 0.0]
    # nominal IMU rate [Hz]; an interval above gap_factor / imu_rate is reported as a gap and
    # propagated with its actual length
    imu_rate: 200.0
    gap_factor: 1.5
    # covariance epochs [Hz] on the absolute grid k / cov_rate, plus one at every GNSS fix (0: only
    # at fixes).  10 Hz changes the solution by < 1e-6 m against propagation at every sample.
    cov_rate: 10.0
    # 1-sigma of a fix [m, NED] when its NavSatFix covariance is unknown or not positive
    gnss_sigma_ned: [0.02, 0.02, 0.04]
    # chi-square gate of the 3-dof normalised innovation (1.0 disables the gate)
    gate_probability: 0.9999
    # initial 1-sigma of position [m], velocity [m/s], attitude [rad] errors (NED axes)
    init_pos_std: [0.05, 0.05, 0.05]
    init_vel_std: [0.01, 0.01, 0.01]
    init_att_std: [0.0001, 0.0001, 0.0005]
    # initial sigma of the sensor states = steady-state sigma of the grade times this factor
    init_sensor_std_scale: 1.0
    # run the RTS smoother at the end of the input
    smooth: true
