"""Logging set-up shared by every process: one line per event, in words, to stderr.

Under systemd, stderr goes to the journal, which adds its own timestamps; the
process name and level stay in the line so `journalctl -u cellctl-*` reads well.
"""

from __future__ import annotations

import logging
import os
import sys


def setup_logging(process: str, verbose: bool = False) -> None:
    level = logging.DEBUG if verbose else getattr(
        logging, os.environ.get("CELLCTL_LOG_LEVEL", "INFO").upper(), logging.INFO
    )
    under_journal = "JOURNAL_STREAM" in os.environ
    fmt = "%(name)s %(levelname)s: %(message)s" if under_journal else (
        "%(asctime)s " + process + " %(name)s %(levelname)s: %(message)s"
    )
    logging.basicConfig(level=level, format=fmt, datefmt="%H:%M:%S", stream=sys.stderr,
                        force=True)
