"""graft_imu: Bag I/O, the bag player node, the base-bag maker and IMU error grafting (signal grafting of Zhang, Niu, Shi 2020)."""
