"""Controller profiles the emulator can impersonate (docs/facts/ur-rtde-facts.md: major 3 selects 125 Hz,
newer majors 500 Hz; version-dependent RTDE variables and script lines follow major/minor)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Profile:
    name: str
    version: tuple[int, int, int, int]  # major, minor, bugfix, build as the RTDE 'v' reply carries them
    rate_hz: float  # controller (and RTDE output) rate
    release_date: str

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def polyscope_version(self) -> str:
        """The dashboard's `PolyscopeVersion` answer (the client regex-matches d.d.d.d)."""
        return f"URSoftware {'.'.join(str(v) for v in self.version)} ({self.release_date})"


PROFILES: dict[str, Profile] = {
    # PolyScope 5.15: remote-control check and serial number apply (minor > 5), no 5.23 torque registers
    "e-series": Profile("e-series", (5, 15, 0, 116035), 500.0, "Dec 04 2023"),
    "cb3": Profile("cb3", (3, 15, 7, 106331), 125.0, "Jul 20 2021"),
}
