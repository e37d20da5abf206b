name: mezouar-goal-near-edge
source: 002_26c9a03aa09f40ed.txt, Mezouar & Chaumette, Sec. III-E.2 and VII-C (the start and target of
  mezouar-planar-large)
notes: The displacement of mezouar-planar-large with the desired camera moved 6 cm along its −x axis, so that the goal
  view puts two marks 26.2 px from the image's right edge, inside the band (margin 20 px + influence 40 px) where the
  visibility potential acts. Measured from the goal's own distance to each wall, the band narrows there and the
  potential vanishes at the goal, so the attraction alone brings the path onto it; with the band measured from the
  margin the path stopped short of the goal and the plan was refused as a local minimum, in every calibration case.
camera: {fx: 800.0, fy: 800.0, cx: 320.0, cy: 240.0, width: 640, height: 480}
target:
  points_m:
  - [-0.05, -0.05, 0.0]
  - [0.05, -0.05, 0.0]
  - [0.05, 0.05, 0.0]
  - [-0.05, 0.05, 0.0]
initial:
  camera_in_target:
    translation_m: [-0.3, -0.55, -0.42]
    rotation_uthetadeg: [28.0, 78.0, 147.0]
desired:
  camera_in_target:
    translation_m: [-0.06, 0.0, -0.3]
    rotation_uthetadeg: [0.0, 0.0, 0.0]
planner:
  waypoints: 500
  secant_rate: 1.0
  noise_px: 0.5
  calibration_cases:
  - {name: correct, intrinsics_error: 0.0, d_star_m: 0.3}
  - {name: coarse, intrinsics_error: 0.2, d_star_m: 0.2}
  - {name: bad, intrinsics_error: 0.5, d_star_m: 0.7}
