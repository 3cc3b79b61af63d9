# The rig's two load cells, one load_cell node each (one microcontroller per HX711):
#   ros2 run softgrip_ros load_cell --ros-args -r __node:=grasp_load_cell \
#       --params-file config/load_cells.yaml
#   ros2 run softgrip_ros load_cell --ros-args -r __node:=push_load_cell \
#       --params-file config/load_cells.yaml
# The ports below are the fake rig's (fake_rig:<name>); on the rig use the boards'
# /dev/serial/by-id/... paths. offset and scale hold until a tare, a span or a calibration file.
/**/grasp_load_cell:
  ros__parameters:
    port: fake_rig:load_cell_grasp
    protocol: binary          # binary | ascii
    channel: 0
    rate: 80.0                # samples/s: 10 | 80 (the HX711's RATE pin)
    frame_id: grasp_load_cell
    axis: x                   # motor 1 pushes the fingertip along -x of the rig (rig.yaml)
    sign: 1
    offset: -35000.0          # counts at no load
    scale: 20000.0            # counts per newton
    calibration_file: ~/.local/share/softgrip_ros/grasp_load_cell.yaml
    reference_force: 10.0     # N, for ~/calibrate_span
    steady_max_stddev: 200.0  # counts
    stale_timeout: 0.5
    frozen_samples: 40        # identical counts in a row (0.5 s at 80 Hz): frozen, no force
    median_window: 0          # 0 off; odd 3..15 against spikes
    lowpass_cutoff: 0.0       # Hz; 0 off
    priority: 35              # SCHED_FIFO for the whole process where permitted, else normal
                              # with a warning (docs/FORCE_CONTROL.md); below the loops' 40

/**/push_load_cell:
  ros__parameters:
    port: fake_rig:load_cell_push
    protocol: binary
    channel: 0
    rate: 80.0
    frame_id: push_load_cell
    axis: x
    sign: 1
    offset: 12000.0
    scale: 40000.0
    calibration_file: ~/.local/share/softgrip_ros/push_load_cell.yaml
    reference_force: 5.0
    steady_max_stddev: 200.0
    stale_timeout: 0.5
    frozen_samples: 40
    median_window: 0
    lowpass_cutoff: 0.0
    priority: 35
