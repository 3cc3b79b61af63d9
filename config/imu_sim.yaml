# imu_driver on the simulated MPU6050 (an in-process bus): the I2C register path, no hardware.
/**/imu_driver:
  ros__parameters:
    transport: sim
    sim_seed: 0
    rate: 1000.0
    dlpf: 3
    gyro_range: 250
    accel_range: 2
    frame_id: imu_link
    priority: 25              # SCHED_FIFO for the whole process where permitted, else normal
                              # with a warning: below the fake rig's boards (30) and the force
                              # path; a late IMU leaves the estimator without a fresh orientation
