# vservo demo cell: a simulated UR5e (our UR controller emulator on 127.0.0.1, spoken to by the real
# ur-rtde client) with an eye-in-hand camera rendered by MuJoCo, servoing onto AprilTag 36h11 id 0.
# Units: metres, seconds, degrees (converted to SI on load). Every key is documented in docs/configuration.md.

robot:
  host: 127.0.0.1          # the emulator listens here (29999 dashboard, 30003 script, 30004 RTDE)
  model: ur5e              # the arm (ur_type), checked against the controller at connect
  frequency_hz: -1         # -1: 500 Hz e-Series / 125 Hz CB3, as the controller reports
  watchdog_hz: 10          # RTDE watchdog: the controller stops the arm 100 ms after the daemon goes silent
  connect_timeout_s: 5
  accel_m_s2: 0.5          # speedL acceleration
  stop_decel_m_s2: 2.0     # speedStop deceleration

camera:
  driver: sim              # sim | uvc | oak
  width: 640
  height: 480
  rate_hz: 30
  frame_timeout_s: 1.0
  camera_in_flange:        # hand-eye transform X_EC
    translation_m: [0.0, 0.05, 0.02]
    rotation_uthetadeg: [0.0, 0.0, 0.0]

target:
  tag_id: 0
  tag_size_m: 0.10

goal:
  camera_in_target:        # desired camera pose X_TD in the tag frame (z out of the tag): 30 cm above it
    translation_m: [0.0, 0.0, 0.30]
    rotation_uthetadeg: [180.0, 0.0, 0.0]

law:
  name: ibvs               # ibvs | ibvs-desired | ibvs-mean | partitioned | depth2d | points3d | pose | pbvs
  gain: 1.0

limits:
  max_linear_m_s: 0.25
  max_angular_deg_s: 45
  clearance_m: 0.01        # no link, the tool or the camera comes closer than this to the cell or the arm

cell:                      # what the safety filter keeps clear of, in the base frame (docs/collision.md)
  obstacles:
    - {name: table, plane: {point_m: [0, 0, 0], normal: [0, 0, 1]}}   # the arm stands on it; free side along the normal
    - {name: target-stand, box: {center_m: [-0.45, -0.15, 0.04975], size_m: [0.16, 0.16, 0.0995]}}   # under the tag
  camera_body:             # the camera's housing on the flange (frame E), around camera_in_flange
    capsule: {a_m: [-0.03, 0.05, 0.005], b_m: [0.03, 0.05, 0.005], radius_m: 0.018}

loop:
  converge_px: 1.0         # RMS corner error below this for converge_frames frames = converged
  converge_frames: 3
  tag_lost_timeout_s: 0.5  # hold still while the tag is lost, stop after this
  max_duration_s: 60
  command_timeout_s: 0.1   # speedStop when no fresh command went out for this long

sim:
  emulator:
    start: true            # start the UR controller emulator on robot.host
    # model: ur5e           # the emulated arm (default robot.model); profile: e-series | cb3 follows it
  fovy_deg: 60
  noise_std: 0.0           # Gaussian sensor noise (grey levels)
  target_in_base:          # where the tag lies on the table, X_BT
    translation_m: [-0.45, -0.15, 0.10]
    rotation_uthetadeg: [0.0, 0.0, 0.0]
  start_offset:            # initial camera pose relative to the desired one, X_DC0
    translation_m: [0.04, -0.03, 0.05]
    rotation_uthetadeg: [8.0, -6.0, 20.0]
  home_q_deg: [0, -90, 90, -90, -90, 0]   # IK seed for the start pose
