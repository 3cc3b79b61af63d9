# Where the rig's boards are: `softgrip up --rig`, `softgrip doctor --rig`,
# `softgrip calibrate-sensors --rig` and `ros2 launch softgrip_ros rig.launch.py ports:=...`
# all read this one file. Copy it (softgrip config path rig_ports.example.yaml), then edit:
#   cp "$(softgrip config path rig_ports.example.yaml)" ~/rig_ports.yaml
# The /dev/softgrip/... names come from config/udev/99-softgrip.rules (docs/HARDWARE.md);
# without those rules use the /dev/serial/by-id/... links, which also survive replugging.
# Every board needs its own port: each node opens its board's port in a process of its own.

imu:
  transport: i2c            # i2c: the MPU6050 on the computer's own bus | serial: imu_bridge
  i2c_bus: 1                # /dev/i2c-1 (a Raspberry Pi's header pins 3 and 5)
  i2c_address: 0x68         # 0x68 with AD0 low, 0x69 with AD0 high
  calibration_file: ~/.local/share/softgrip_ros/imu_calibration.yaml
# The IMU behind the imu_bridge board instead (firmware/imu_bridge):
# imu:
#   transport: serial
#   port: /dev/softgrip/imu
#   latency: 0.002          # s: the USB adapter's delay, taken off the stamps
#   calibration_file: ~/.local/share/softgrip_ros/imu_calibration.yaml

load_cell_grasp:            # the HX711 in motor 1's force path (firmware/load_cell_board)
  port: /dev/softgrip/load_cell_grasp
  protocol: binary          # binary (our firmware) | ascii (a sketch printing lines)
  calibration_file: ~/.local/share/softgrip_ros/grasp_load_cell.yaml

load_cell_push:             # the HX711 that measures the external force F1
  port: /dev/softgrip/load_cell_push
  protocol: binary
  calibration_file: ~/.local/share/softgrip_ros/push_load_cell.yaml

motor_grasp:                # motor 1's driver board (firmware/motor_driver_board)
  port: /dev/softgrip/motor_grasp
  motor_id: 0

motor_push:                 # the second linear motor, which pushes F1
  port: /dev/softgrip/motor_push
  motor_id: 0

rig_file: ''                # the estimator's rig description; empty: the installed rig.yaml
