"""The fault-injection suite (issue 4, item 7): each fault injected into a servoing simulated cell, with
its stop latency measured from the emulator's own joint speeds."""
