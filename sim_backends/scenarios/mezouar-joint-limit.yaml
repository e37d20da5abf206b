name: mezouar-joint-limit
source: 002_26c9a03aa09f40ed.txt, Mezouar & Chaumette, Sec. VII-E, Fig. 20-21 (in its spirit)
notes: The planar target of mezouar-planar-large seen by a camera on a UR5e flange, initial camera 0.45 m from the
  target centre, turned by u.theta=(20,-30,90) deg. The paper's arm and limits are not given, so the cell's software limit
  on the elbow (q3 <= 140 deg) plays the part of q5 in Fig. 20 - the end pose needs q3 = 114 deg, but the joint path of
  the visibility-only plan overshoots to q3 = 148 deg; with the joint-limit potential every joint stays 5 deg inside
  its limit.
camera: {fx: 800.0, fy: 800.0, cx: 320.0, cy: 240.0, width: 640, height: 480}
target:
  points_m:
  - [-0.05, -0.05, 0.0]
  - [0.05, -0.05, 0.0]
  - [0.05, 0.05, 0.0]
  - [-0.05, 0.05, 0.0]
initial:
  camera_in_target:
    translation_m: [0.04157, 0.23703, -0.38016]
    rotation_uthetadeg: [20.0, -30.0, 90.0]
desired:
  camera_in_target:
    translation_m: [0.0, 0.0, -0.3]
    rotation_uthetadeg: [0.0, 0.0, 0.0]
robot:
  model: ur5e
  base_in_target:
    translation_m: [-0.4279, 0.091, 0.0471]
    rotation_uthetadeg: [-3.945, 167.072, 47.505]
  q0_deg: [0.0, -100.0, 100.0, -90.0, -90.0, 0.0]
  q_min_deg: [-360.0, -360.0, -180.0, -360.0, -360.0, -360.0]
  q_max_deg: [360.0, 360.0, 140.0, 360.0, 360.0, 360.0]
planner:
  waypoints: 500
  target: known
  chi: 1.0
  joint_margin_deg: 5.0
  joint_influence_deg: 20.0
