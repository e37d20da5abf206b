# A real cell: UR5e e-Series with a Luxonis OAK on the flange. Copy to /etc/vservo/cell.yaml and edit.
# Before the first run: `vservo check --config /etc/vservo/cell.yaml`, calibrate (docs/calibration.md) and walk through the hardware acceptance checklist.

robot:
  host: 192.168.1.10       # the controller's address (remote control enabled on the pendant)
  model: ur5e              # the arm (ur_type, docs/robot-models.md); a controller that is another is refused
  frequency_hz: -1
  watchdog_hz: 10          # the controller stops the arm 100 ms after the daemon goes silent
  connect_timeout_s: 5
  accel_m_s2: 0.5
  stop_decel_m_s2: 2.0

camera:
  driver: oak              # oak (depthai) | uvc (OpenCV)
  device: ""               # OAK device id (MxId); empty = the only one attached
  width: 1280
  height: 800
  rate_hz: 30
  frame_timeout_s: 0.5
  calibration_file: /etc/vservo/camera.yaml   # from `vservo calib intrinsics/handeye`: K, dist and X_EC

target:
  family: 36h11            # AprilTag 36h11 | 36h10 | 25h9 | 16h5, or aruco_4x4_50 ... aruco_original
  tag_id: 3
  tag_size_m: 0.080
  # board: board_2x2.yaml  # several markers instead (a board file beside this one; docs/targets.md)

goal:
  camera_in_target:
    translation_m: [0.0, 0.0, 0.25]
    rotation_uthetadeg: [180.0, 0.0, 0.0]

law:
  name: partitioned
  gain: 0.8

limits:
  max_linear_m_s: 0.10     # start slow on a new cell
  max_angular_deg_s: 20
  max_linear_accel_m_s2: 0.3
  max_angular_accel_deg_s2: 60
  workspace_min_m: [-0.70, -0.70, 0.05]   # TCP box in the base frame: keep the tool off the table
  workspace_max_m: [0.70, 0.70, 0.80]
  joint_margin_deg: 6
  horizon_s: 0.5
  clearance_m: 0.02        # no link, the tool or the camera comes closer than this to the cell or the arm

cell:                      # docs/collision.md: measure these in the base frame (the pendant's TCP readout)
  obstacles:
    - {name: table, plane: {point_m: [0, 0, 0], normal: [0, 0, 1]}}   # the arm stands on it
    - {name: target-plate, box: {center_m: [0.45, 0.0, 0.005], size_m: [0.20, 0.20, 0.01]}}
  tool:                    # what the flange carries (frame E), here a 12 cm probe
    capsule: {a_m: [0, 0, 0], b_m: [0, 0, 0.12], radius_m: 0.02}
  camera_body:             # an OAK-D on its bracket (frame E)
    box: {center_m: [0.0, 0.07, 0.02], size_m: [0.11, 0.055, 0.035]}

loop:
  converge_px: 1.0
  converge_frames: 5
  tag_lost_timeout_s: 0.3
  max_duration_s: 30
  command_timeout_s: 0.1

record:
  folder: /var/lib/vservo/runs
  image_encoding: jpeg
