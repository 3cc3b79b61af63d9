# One force loop per linear motor:
#   ros2 run softgrip_ros force_controller --ros-args -r __node:=grasp_force_controller \
#       --params-file config/force_controllers.yaml
#   ros2 run softgrip_ros force_controller --ros-args -r __node:=push_force_controller \
#       --params-file config/force_controllers.yaml
# Each starts disabled: call ~/enable (std_srvs/SetBool) with data: true. The ports are the fake
# rig's (fake_rig:<name>); on the rig, give each the driver board's /dev/serial/by-id/... path.
/**/grasp_force_controller:
  ros__parameters:
    motor_port: fake_rig:motor_grasp
    motor_id: 0
    command_timeout_ms: 100   # the driver zeroes the motor after this long without a command
    newtons_per_unit: 60.0    # N at full drive: motors.grasp.max_force in rig.yaml
    force_topic: /grasp_load_cell/force
    axis: x
    estop_topic: /softgrip/estop
    rate: 500.0               # Hz
    loop_priority: 40         # SCHED_FIFO for the loop thread where permitted, else normal
                              # with a warning (docs/FORCE_CONTROL.md); 0: never ask
    setpoint: 0.0             # N
    setpoint_timeout: 0.0     # s: 0 holds the grasp however long its setpoint's source is
                              # silent, so a network partition never drops the cube
                              # (docs/DEPLOYMENT.md)
    kp: 0.5
    kd: 0.0
    ki: 0.0
    feed_forward: 1.0
    derivative_cutoff: 20.0   # Hz
    min_output: -10.0         # N
    max_output: 45.0          # N
    slew_rate: 2000.0         # N/s
    setpoint_rate: 150.0      # N/s: 0 -> 30 N in 0.2 s, which the rig follows with ~2 % overshoot
    stale_timeout: 0.1        # s: older force data zeroes the motor and faults. 8 samples at
                              # 80/s: with the whole suite on a 2-core machine, 50 ms tripped
                              # on scheduling stalls (docs/FORCE_CONTROL.md)
    max_force: 50.0           # N: a larger measured force zeroes the motor and faults

/**/push_force_controller:
  ros__parameters:
    motor_port: fake_rig:motor_push
    motor_id: 0
    command_timeout_ms: 100
    newtons_per_unit: 20.0    # motors.push.max_force
    force_topic: /push_load_cell/force
    axis: x
    estop_topic: /softgrip/estop
    rate: 500.0
    loop_priority: 40
    setpoint: 0.0
    setpoint_timeout: 1.0     # s: the push's load comes off (to 0 N, at setpoint_rate) when
                              # its setpoint is not given again for 1 s (docs/DEPLOYMENT.md)
    kp: 0.5
    kd: 0.0
    ki: 0.0
    feed_forward: 1.0
    derivative_cutoff: 20.0
    min_output: -5.0
    max_output: 15.0
    slew_rate: 1000.0
    setpoint_rate: 100.0
    stale_timeout: 0.1
    max_force: 15.0
