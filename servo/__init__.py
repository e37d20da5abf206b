"""vservo's pure math: SE(3), camera models, UR kinematics, visual features, control laws.

Depends on numpy and scipy only; no I/O, threads or sockets.
"""
