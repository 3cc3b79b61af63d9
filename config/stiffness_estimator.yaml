# The stiffness estimator (docs/ESTIMATOR.md). Its inputs are wired by remapping:
#   ros2 run softgrip_ros stiffness_estimator --ros-args
#     --params-file config/stiffness_estimator.yaml
#     -r grasp_force:=/grasp_load_cell/force -r external_force:=/push_load_cell/force
# (imu/data is the IMU driver's default topic.)
/**/stiffness_estimator:
  ros__parameters:
    rig_file: ''              # empty: the installed config/rig.yaml
    frame_id: cube            # the object frame of rig.yaml (inferred wrenches)
    reference_frame_id: cube_reference  # the cube at its reference pose (predicted pose)
    grasp_axis: x             # the grasp load cell measures along x (config/load_cells.yaml)
    grasp_sign: 1
    external_axis: x          # and so does the push cell; positive: along F1's direction
    external_sign: 1
    inverse_rate: 100.0       # Hz: the IMU runs at 1 kHz; a static model needs far less
    stale_timeout: 0.2        # s
    stiffness_tolerance: 0.5  # N of grasp-force change that rebuilds K_G
    min_grasp: 2.0            # N
    max_condition: 1000.0     # the default rig's F1 inversion has about 151
    auto_reference: true
    steady_time: 1.0          # s
    steady_tolerance: 0.3     # N
    steady_rotation: 0.001    # rad: and the IMU orientation still within this (docs/TRIALS.md)
    reference_max_external: 0.3  # N
    reference_rearm: 2.0      # N
    # Model values may be changed at run time (validated; a bad one is refused with a reason):
    # fingertips.<name>.diameter | thickness | youngs_modulus | poisson_ratio,
    # contact_model.m | n | source. Their defaults are the rig file's.
