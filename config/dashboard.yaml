# The live dashboard (docs/DASHBOARD.md):
#   ros2 run softgrip_ros dashboard --ros-args --params-file config/dashboard.yaml
# then open the address it logs. It moves motors (e-stop, enable), so it serves this machine
# only unless host is set; off loopback every request needs the token.
/**/dashboard:
  ros__parameters:
    host: 127.0.0.1
    port: 8080                # 0: any free port
    token: ''                 # off loopback, empty: one is generated and logged at start
    rate: 25.0                # frames/s to the page, however fast the topics run
    window: 30.0              # s of frames kept for a page that opens late
    stale: 0.5                # s of silence before a series shows a gap
    estop_topic: /softgrip/estop
    controllers: [grasp_force_controller, push_force_controller]
    rig_file: ''              # empty: the installed config/rig.yaml (the direction of F1)
