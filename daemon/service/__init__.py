"""systemd integration: sd_notify, stop signals and the service lifecycle around the servo loop."""
