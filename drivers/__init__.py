"""Hardware edges: robot, camera, detector and serial drivers behind small interfaces."""
