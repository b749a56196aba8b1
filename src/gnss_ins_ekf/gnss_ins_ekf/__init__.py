"""gnss_ins_ekf: Navigation core (WGS-84 earth model, attitude, strapdown mechanization and its inverse) and the 21-state loosely coupled GNSS/INS EKF with RTS smoothing."""
