"""The vservo service: config, wiring, servo loop, safety, CLI."""
