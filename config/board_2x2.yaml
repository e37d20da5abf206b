# A 2x2 board of AprilTag 36h11 markers, ids 0..3 (0 top left, 1 top right, 2 bottom left, 3 bottom
# right), 45 mm markers 10 mm apart: 100 mm across, as config/sim.yaml's single tag. The target frame T
# is at the board centre, x right, y up, z out of the board. Print it with
# `vservo target render --board config/board_2x2.yaml --out board.png`.
grid: {rows: 2, cols: 2, marker_size_m: 0.045, gap_m: 0.01, first_id: 0}
min_markers: 1           # servo while at least this many markers are seen and agree with the board
