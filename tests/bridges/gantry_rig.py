"""A simulated gantry behind a real pty for the bridge tests: drives, slcan adapter, clock."""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from pathlib import Path

from cellctl.sim.emulators.cia402_drive import GantryDrives
from cellctl.sim.emulators.slcan_pty import SlcanPty
from firmware_bridge.gantry.config import GantryConfig, load_gantry_config


class GantryRig:
    """Three emulated drives on an slcan pty, moving in simulated time at `speedup`."""

    def __init__(self, speedup: float = 20.0, link: Path | None = None,
                 cfg: GantryConfig | None = None) -> None:
        # a generous heartbeat timeout: the test machine is shared and may stall a thread
        self.cfg = cfg or replace(load_gantry_config(), heartbeat_timeout_s=1.0)
        self.speedup = speedup
        self.drives = GantryDrives(self.cfg)
        self.pty = SlcanPty(self.drives.wire_bus(), link=link)
        self.path = self.pty.start()
        self.channel = f"slcan:{link or self.path}"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(0.005):
            now = time.monotonic()
            self.drives.tick((now - last) * self.speedup)
            last = now

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.pty.stop()
        self.drives.close()
