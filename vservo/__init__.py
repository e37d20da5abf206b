"""vservo: visual servoing for Universal Robots arms.

The one import name the distribution installs. Its layers live in the project's top-level folders and
are mapped in by pyproject.toml: `vservo.servo` (servo/), `vservo.drivers` (drivers/), `vservo.calib`
(calib/), `vservo.sim_backends` (sim_backends/) and `vservo.daemon` (daemon/).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vservo")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"
