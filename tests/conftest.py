"""Test-wide guards: no test may send LCM traffic to the machine's network."""

from __future__ import annotations

import os

import pytest

# Every Bus() without an explicit URL stays inside the test process.
os.environ["LCM_DEFAULT_URL"] = "memq://"


@pytest.fixture
def memq_bus():
    from cellctl.bus import Bus

    return Bus("memq://")


@pytest.fixture
def hub():
    """An LCM TCP hub on 127.0.0.1 for tests that span processes."""
    from cellctl.bus.hub import Hub

    with Hub() as running:
        yield running
