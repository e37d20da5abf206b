# vservo fixed-camera demo cell (eye-to-hand, docs/eye-to-hand.md): a simulated UR5e (our UR controller
# emulator on 127.0.0.1, spoken to by the real ur-rtde client) carries AprilTag 36h11 id 0 on its flange
# under a camera on a stand 0.7 m above the table, rendered by MuJoCo; the arm brings the tag to where the
# camera should see it.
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
  mount: fixed             # hand (on the flange) | fixed (on a stand, watching a marker on the tool)
  camera_in_base:          # X_BC: the camera 0.7 m above the table, looking straight down
    translation_m: [-0.385, -0.22, 0.70]
    rotation_uthetadeg: [180.0, 0.0, 0.0]

target:
  tag_id: 0                # the tool's marker
  tag_size_m: 0.08
  marker_in_flange:        # X_EM: on a bracket 16 cm beside the flange's axis (clear of the wrist in the
    translation_m: [0.0, 0.16, 0.0]   # camera's view), facing back up the arm
    rotation_uthetadeg: [180.0, 0.0, 0.0]

goal:
  marker_in_camera:        # X_CM*: where the camera should see the tool's marker, 35 cm below it, facing it
    translation_m: [0.065, -0.02, 0.35]
    rotation_uthetadeg: [180.0, 0.0, 0.0]
  # marker_in_base: X_BM* instead (through camera_in_base); or the relative task, with target.part_tag_id:
  # tool_in_part: X_PE*, the flange in the part marker's frame

law:
  name: ibvs               # ibvs | ibvs-desired | ibvs-mean | partitioned | depth2d | points3d | pose | pbvs
                           # (not planned: it has no eye-to-hand form)
  gain: 1.0

limits:
  max_linear_m_s: 0.25
  max_angular_deg_s: 45

cell:                      # what the safety filter keeps clear of, in the base frame (docs/collision.md)
  obstacles:
    - {name: table, plane: {point_m: [0, 0, 0], normal: [0, 0, 1]}}   # the arm stands on it; free side along the normal
    - {name: part-stand, box: {center_m: [-0.45, -0.20, 0.09975], size_m: [0.16, 0.16, 0.1995]}}   # under the part's marker
    - {name: camera-stand, box: {center_m: [-0.385, -0.22, 0.73], size_m: [0.1, 0.04, 0.06]}}   # the fixed camera's housing, above X_BC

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
  target_in_base:          # the part's marker on its 20 cm stand, X_BT (rendered with target.part_tag_id)
    translation_m: [-0.45, -0.20, 0.20]
    rotation_uthetadeg: [0.0, 0.0, 0.0]
  start_offset:            # initial tool-marker pose relative to the desired one, X_M*M0
    translation_m: [0.05, -0.04, -0.06]
    rotation_uthetadeg: [6.0, -5.0, 20.0]
  # camera_in_base, marker_in_flange: the cell as it really is, when the config's poses are off
  home_q_deg: [0, -90, 90, -90, -90, 0]   # IK seed for the start pose
