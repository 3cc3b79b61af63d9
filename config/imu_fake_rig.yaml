# imu_driver against the fake rig (ros2 run softgrip_ros fake_rig): its emulated microcontroller
# forwards the simulated MPU6050's registers over a pseudo-terminal, as a real one would over USB.
/**/imu_driver:
  ros__parameters:
    transport: serial
    port: ''                  # empty: <the fake rig's default run directory>/imu
    protocol: binary
    baud: 500000
    latency: 0.0              # s: no USB on a pty
    rate: 1000.0              # what the board samples at: used for diagnostics
    dlpf: 3
    gyro_range: 250           # must match what the firmware configured
    accel_range: 2
    frame_id: imu_link
    priority: 25              # SCHED_FIFO for the whole process where permitted, else normal
                              # with a warning: below the fake rig's boards (30) and the force
                              # path; a late IMU leaves the estimator without a fresh orientation
    calibration_samples: 1000
