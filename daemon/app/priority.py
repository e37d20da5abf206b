"""The CPU priority of a process that drives the arm (`vservo run`, `vservo serve`, `vservo calib
capture`): its loop works to the camera's frame period and the command timeout, so on a host shared with
other work it runs ahead of that work where the system allows it (CAP_SYS_NICE, or systemd's
LimitNICE=). The robot link's child, which feeds the controller's watchdog, and the UR emulator run
further ahead still (drivers/robot_link/child.py LINK_NICE)."""

from __future__ import annotations

import logging

from vservo.drivers.child_lifetime import raise_priority

log = logging.getLogger(__name__)
SERVO_NICE = -5


def servo_process_priority() -> bool:
    """This process, every thread of it so far and every one it starts later, at SERVO_NICE."""
    if raise_priority(SERVO_NICE):
        return True
    log.info("servo process at normal priority: no permission for nice %d (systemd: LimitNICE=%d)",
             SERVO_NICE, SERVO_NICE)
    return False
