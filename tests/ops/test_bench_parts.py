"""`cellctl bench collect`'s per-state breakdown, from cell_state_t transitions alone."""

from __future__ import annotations

import pytest

from cellctl.bench.collect import state_breakdown


def test_time_per_cycle_in_each_state_between_two_grasps():
    ms = 1000   # utime is in microseconds
    changes = [(0, "WEIGH"), (10 * ms, "HOME"), (30 * ms, "CAPTURE"), (40 * ms, "FILL"),
               (45 * ms, "CAPTURE"), (55 * ms, "FILL"), (60 * ms, "WEIGH"), (70 * ms, "HOME"),
               (90 * ms, "CAPTURE"), (100 * ms, "FILL"), (105 * ms, "WEIGH"),
               (120 * ms, "HOME")]
    # grasps are announced at 5 ms (cycle 0) and 65 ms, 110 ms: two timed cycles
    out = state_breakdown(changes, 5 * ms, 110 * ms, 2)
    assert out["HOME"] == pytest.approx((20.0, 1.0))
    assert out["CAPTURE"] == pytest.approx((15.0, 1.5))
    assert out["FILL"] == pytest.approx((7.5, 1.5))
    assert out["WEIGH"] == pytest.approx((12.5, 1.0))    # 10 ms and 15 ms
    assert sum(total for total, _ in out.values()) == pytest.approx((120 - 10) / 2)


def test_a_c_function_counts_for_the_part_that_called_it():
    """`bench sim --profile`: cv2.inpaint's time (a C function) is the depth fill's, so
    vision's, not "other"; the shares sum to one."""
    import cProfile

    import numpy as np

    from cellctl.bench.parts import OTHER, part_of, shares
    from cellctl.vision import fill

    assert part_of(fill.__file__).startswith("vision")
    assert part_of("/usr/lib/python3.11/json/decoder.py") == OTHER
    depth = np.random.default_rng(0).uniform(500, 600, (240, 320)).astype(np.float32)
    depth[::7, ::5] = np.nan
    profile = cProfile.Profile()
    profile.enable()
    for _ in range(3):
        fill.inpaint_depth(depth)
    profile.disable()
    out = dict(shares(profile))
    assert sum(out.values()) == pytest.approx(1.0)
    assert out[part_of(fill.__file__)] > 0.9
