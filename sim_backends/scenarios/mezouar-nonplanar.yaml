name: mezouar-nonplanar
source: 002_26c9a03aa09f40ed.txt, Mezouar & Chaumette, Sec. VII-D, Fig. 16-19
notes: Unknown non-planar target of nine marks on three planes (the paper's shape is not given; here three parallel
  steps, at 0, -6 and +8 cm along the desired optical axis), desired camera 0.70 m from the reference plane through the
  three outer marks (the largest triangle in the desired image, servo/planning/homography.py reference_points), which
  is d* of the correct calibration. Displacement between desired and initial camera frames t=(-672,-1062,468) mm,
  u.theta=(30.6,56,137) deg; the sign of t_z is flipped (only then do both views see the target, as in
  mezouar-planar-large). 800 waypoints; d* 0.7, 0.5 and 1.0 m with correct, 20 % and 50 % intrinsics errors. The paper
  reports that the three cases are satisfactory, no figure. Classic IBVS retreats without bound, PBVS loses the target
  and the plan without the visibility potential leaves the image (refused as a wall).
camera: {fx: 800.0, fy: 800.0, cx: 320.0, cy: 240.0, width: 640, height: 480}
target:
  points_m:
  - [-0.12, -0.09, 0.0]
  - [0.12, -0.09, 0.0]
  - [0.0, 0.12, 0.0]
  - [-0.05, -0.02, -0.06]
  - [0.05, -0.02, -0.06]
  - [0.0, 0.05, -0.06]
  - [-0.08, 0.04, 0.08]
  - [0.08, 0.04, 0.08]
  - [0.0, -0.05, 0.08]
initial:
  camera_in_target:
    translation_m: [-0.672, -1.062, -1.168]
    rotation_uthetadeg: [30.6, 56.0, 137.0]
desired:
  camera_in_target:
    translation_m: [0.0, 0.0, -0.7]
    rotation_uthetadeg: [0.0, 0.0, 0.0]
planner:
  waypoints: 800
  secant_rate: 1.0  # the tracking law's secant estimate of L̂ (servo/planning/secant.py); 0 is the paper's fixed L̂
  noise_px: 0.5
  calibration_cases:
  - {name: correct, intrinsics_error: 0.0, d_star_m: 0.7}
  - {name: coarse, intrinsics_error: 0.2, d_star_m: 0.5}
  - {name: bad, intrinsics_error: 0.5, d_star_m: 1.0}
