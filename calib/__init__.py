"""CMM-style calibration: the arm plays the coordinate measuring machine of the source paper
(000_95bdf1f8cc59db75.txt, tail and Table III; docs/facts/calibration-notes.md).

Modules, one job each:
- lattice: synthetic lattices (protocol of the notes) and the X,Y,Z,u,v CSV format
- projection: single-view models (OpenCV radial-tangential, one-parameter division) on a flat parameter
  vector, analytic / central-difference Jacobians
- dlt, eigen, nonlinear: the three methods of Table III (linear DLT; linear with distortion as an
  eigenvalue problem, no initial guess; robust Levenberg–Marquardt); result: what they return
- crb: Fisher information and the Cramér–Rao bound; stereo: triangulation and Table III's measures
- handeye (+ handeye_sim): OpenCV closed forms as seeds, errors-in-variables refinement, its bound
- quality: χ² test, cross-validation between disjoint halves, projection-uncertainty map, replacement rule
- calibration_file: the YAML/JSON file the daemon reads, the one reader of every format;
  calibration_formats: ROS camera_info and OpenCV FileStorage files; report: PNGs and summary JSON
- dataset, capture: the capture session on disk and the grid capture on a Robot/Camera/Detector
- pipeline: method + quality + summary, as `vservo calib intrinsics` runs them

Command line: `vservo calib capture | intrinsics | handeye` (daemon/commands/calib.py).
"""
