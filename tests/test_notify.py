"""A service process's life under systemd: notifications, and the stop on a signal."""

from __future__ import annotations

import logging
import os
import signal
import socket

import pytest

from cellctl.notify import SystemdNotifier, stop_on_signals


def test_systemd_notify_datagrams(tmp_path, monkeypatch) -> None:
    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    notifier = SystemdNotifier()
    assert notifier.enabled and notifier.watchdog_interval_s == 1.0
    notifier.ready("idle")
    notifier.watchdog()
    notifier.watchdog()  # within the interval: not sent again
    server.settimeout(1)
    assert server.recv(100) == b"READY=1\nSTATUS=idle"
    assert server.recv(100) == b"WATCHDOG=1"
    server.settimeout(0.1)
    with pytest.raises(TimeoutError):
        server.recv(100)


def test_notify_is_silent_without_systemd(monkeypatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = SystemdNotifier()
    assert not notifier.enabled
    notifier.ready()  # no socket, no error


def test_sigterm_and_sigint_set_the_stop_and_say_so(caplog) -> None:
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        with caplog.at_level(logging.INFO, logger="process"):
            stop = stop_on_signals("gantry bridge")
            assert not stop.is_set()
            os.kill(os.getpid(), signal.SIGTERM)
            assert stop.wait(2.0)
            os.kill(os.getpid(), signal.SIGINT)     # a second signal: still stopping, once said
            stop = stop_on_signals("planner")
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.wait(2.0)
        said = [r.getMessage() for r in caplog.records if r.name == "process"]
        assert said == ["gantry bridge: got SIGTERM, stopping", "planner: got SIGINT, stopping"]
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
