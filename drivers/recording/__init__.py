"""Run recording (MCAP with Foxglove schemas), reading back, and the topic names (channels.py)."""

from vservo.drivers.recording.reader import Recording, Tick, read_recording
from vservo.drivers.recording.recorder import Recorder, default_run_path

__all__ = ["Recorder", "Recording", "Tick", "default_run_path", "read_recording"]
