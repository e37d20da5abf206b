name: mezouar-joint-limit
source: 002_26c9a03aa09f40ed.txt, Mezouar & Chaumette, Sec. VII-E, Fig. 20-21 (in its spirit)
notes: The planar target of mezouar-planar-large seen by a camera on a UR5e flange, initial camera 0.43 m from the
  target, turned by u.theta=(4.3,39.6,159.2) deg. The paper's arm and limits are not given, so a software limit of the cell
  on wrist 1 (q4 <= -85 deg) plays the part of q5 in Fig. 20 - start and end need q4 = -100 and -98.5 deg, but the joint
  path of the visibility-only plan overshoots to q4 = -81 deg; with the joint-limit potential (margin 3 deg, influence
  10 deg) every joint stays 3 deg inside its limit.
camera: {fx: 800.0, fy: 800.0, cx: 320.0, cy: 240.0, width: 640, height: 480}
target:
  points_m:
  - [-0.05, -0.05, 0.0]
  - [0.05, -0.05, 0.0]
  - [0.05, 0.05, 0.0]
  - [-0.05, 0.05, 0.0]
initial:
  camera_in_target:
    translation_m: [-0.08396, -0.18436, -0.38226]
    rotation_uthetadeg: [4.2798, 39.64, 159.2272]
desired:
  camera_in_target:
    translation_m: [0.0, 0.0, -0.3]
    rotation_uthetadeg: [0.0, 0.0, 0.0]
robot:
  model: ur5e
  base_in_target:
    translation_m: [-0.45899, -0.21394, -0.05317]
    rotation_uthetadeg: [107.8139, -125.6281, 61.245]
  q0_deg: [0.0, -120.0, 130.0, -100.0, -60.0, 0.0]
  q_min_deg: [-360.0, -360.0, -180.0, -360.0, -360.0, -360.0]
  q_max_deg: [360.0, 360.0, 180.0, -85.0, 360.0, 360.0]
planner:
  waypoints: 500
  target: known
  chi: 1.0
  joint_margin_deg: 3.0
  joint_influence_deg: 10.0
  noise_px: 0.5

