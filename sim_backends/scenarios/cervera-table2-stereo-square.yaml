name: cervera-table2-stereo-square
source: 001_fe7eab1d737ac024.txt, Cervera et al., Sec. 4.2 (stereo rig) and Sec. 4.3, Table 2 (poses)
notes: 'Sec. 4.2''s planar target (an 11 cm square and its centre) on Table 2''s poses, beside
  cervera-table2-stereo (Table 2''s own target, a tetrahedron): here the disparity law has a local minimum at 2.3 px
  (tests/test_stereo.py). The stereo experiment of Sec. 4.2 on the poses of Table 2: a rectified rig with F_u = 300, F_v = 450,
  b = 118 mm (the scenario camera is the left one, the right one 118 mm along its x axis), 200x200 images,
  almost-uniform noise of +-1 px in u and +-2 px in v in both views, pixel coordinates quantised to the
  200x200 grid; target an 11 cm square and its centre point; lambda = 0.5. Features come from the two
  views: disparity (eqs. 12-15), or triangulated points for 3D points (eq. 16) and the object pose (eqs. 21-25).
  Poses are the left camera''s. Initial: Table 2''s, with the rig (not the left camera) centred on the target.
  Desired: Table 2''s rotation at Table 2''s distance from the target (0.538 m), rig aimed at its centre (Table 2''s
  own translation puts the target outside this 200x200, F_u = 300 view).'
camera:
  fx: 300.0
  fy: 450.0
  cx: 99.5
  cy: 99.5
  width: 200
  height: 200
  stereo: {baseline_m: 0.118, noise_px: [1.0, 2.0], quantisation_px: 1.0}
target:
  points_m:
  - [-0.055, -0.055, 0.0]
  - [0.055, -0.055, 0.0]
  - [0.055, 0.055, 0.0]
  - [-0.055, 0.055, 0.0]
  - [0.0, 0.0, 0.0]
initial:
  camera_in_target:
    translation_m: [-0.059, 0.0, -0.5]
    rotation_uthetadeg: [0.0, 0.0, 0.0]
desired:
  camera_in_target:
    translation_m: [-0.2616, 0.0953, -0.4641]
    rotation_uthetadeg: [-6.0, 26.0, -50.0]
