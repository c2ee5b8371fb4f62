"""FAULT: motion stopped, the reason published; only RESET (to IDLE) leaves it."""

from __future__ import annotations

import logging

from cellctl.controller.context import Cell
from cellctl.controller.states.base import StateWork

log = logging.getLogger("controller.fault")


class Fault(StateWork):
    name = "FAULT"

    def on_enter(self, cell: Cell) -> None:
        cell.faults += 1
        cell.devices.gantry.stop()

    def on_exit(self, cell: Cell) -> None:
        clear_device_faults(cell)


def clear_device_faults(cell: Cell) -> None:
    """On RESET: ask a device that reports a fault to clear it (gantry fault reset,
    gripper reboot). Whether it worked shows when the next run moves it."""
    if cell.devices.gantry.fault():
        log.info("asking the gantry to reset its drive fault")
        cell.devices.gantry.fault_reset()
    if cell.devices.gripper.fault():
        log.info("asking the gripper to reboot to clear its hardware error")
        cell.devices.gripper.reboot()
