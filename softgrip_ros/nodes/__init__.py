"""The ROS 2 shell: one thin module per executable (parameters, topics, calls into the core)."""

#: Each node module with a ``PARAMETERS`` spec (softgrip_ros/parameters.py), and the doc that
#: carries its generated table (tools/param_tables.py writes it; a test holds the two equal).
PARAMETER_DOCS = {
    'force_controller': 'docs/FORCE_CONTROL.md',
    'stiffness_estimator': 'docs/ESTIMATOR.md',
    'imu_driver': 'docs/IMU.md',
    'load_cell': 'docs/LOAD_CELLS.md',
    'fake_rig': 'docs/FAKE_RIG.md',
    'dashboard': 'docs/DASHBOARD.md',
    'recorder': 'docs/TRIALS.md',
}
