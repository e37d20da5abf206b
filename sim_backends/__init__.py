"""Simulated hardware: UR controller emulator, rendered camera, scenario runner."""

# What needs MuJoCo (the sim extra), and how to get the GL backend it renders offscreen with on the CPU
# (what `make setup` installs)
SIM_CAMERA = "the simulated camera (MuJoCo)"
EGL_FIX = "install Mesa EGL (Debian/Ubuntu: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)"
