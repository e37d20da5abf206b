"""Simulated hardware: UR controller emulator, rendered camera, scenario runner."""
