"""The fault-injection suite: each fault injected into a servoing simulated cell, with
its stop latency measured from the emulator's own joint speeds."""
