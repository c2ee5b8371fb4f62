"""The self-pipe wake-up a callback thread gives a select() loop."""

from __future__ import annotations

import select
import threading

from cellctl.bus.wake import WakePipe


def test_set_from_another_thread_wakes_select_until_cleared():
    wake = WakePipe()
    try:
        assert select.select([wake.fileno()], [], [], 0.0)[0] == []
        threading.Thread(target=wake.set).start()
        assert select.select([wake.fileno()], [], [], 2.0)[0] == [wake.fileno()]
        wake.clear()
        assert select.select([wake.fileno()], [], [], 0.0)[0] == []
    finally:
        wake.close()


def test_many_sets_never_block_and_one_clear_drains_them():
    wake = WakePipe()
    try:
        for _ in range(200_000):            # more than a pipe holds: set() must not block
            wake.set()
        wake.clear()
        assert select.select([wake.fileno()], [], [], 0.0)[0] == []
    finally:
        wake.close()
    wake.close()                            # twice is harmless
