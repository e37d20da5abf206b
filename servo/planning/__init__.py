"""Path planning for robust image-based control (002_26c9a03aa09f40ed.txt, Mezouar & Chaumette):
a potential-field camera path in pose space, its image trajectories made C² in time, tracked by the
`planned` law (servo/laws/planned.py). Pure numpy/scipy; the robot kinematics are passed in."""
