"""Scales: whole grams, unstable while settling, overload beyond capacity."""

from __future__ import annotations

import pytest

from cellctl.sim.scale import ScaleModel


def test_resolution_and_settling():
    s = ScaleModel(capacity_g=12000, tare_g=1400, resolution_g=1)
    s.update(2000.4, 0.0)
    assert s.reading(10.0).displayed_g == 2000.0
    assert s.reading(10.0).stable
    s.update(2022.7, 20.0)  # a place
    early = s.reading(20.1)
    assert not early.stable
    late = s.reading(23.0)
    assert late.stable and late.displayed_g == 2023.0
    # the oscillation really moves the display while unstable
    shown = {s.reading(20.0 + k * 0.05).displayed_g for k in range(10)}
    assert len(shown) > 1


def test_overload_and_zero():
    s = ScaleModel(capacity_g=5000, tare_g=1000, resolution_g=1)
    s.update(3999.0, 0.0)
    assert not s.reading(5.0).overload
    s.update(4100.0, 10.0)
    assert s.reading(15.0).overload
    s.zero(16.0)
    assert s.reading(16.0).displayed_g == 0.0


def test_coarser_resolution_and_bad_config():
    s = ScaleModel(capacity_g=12000, tare_g=0, resolution_g=5)
    s.update(1234.0, 0.0)
    assert s.reading(9.0).displayed_g == 1235.0
    with pytest.raises(ValueError):
        ScaleModel(capacity_g=0)
