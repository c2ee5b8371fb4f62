"""The controller's states and transitions: one table, read by the machine and the diagram.

Algorithm 1 of the paper is the cycle HOME > SELECT_TRAY > CAPTURE > FILL > PLAN > PICK >
PLACE > WEIGH > HOME; IDLE, PAUSED, FAULT and ESTOP are what a real cell needs around it.
"""

from __future__ import annotations

CYCLE = ["HOME", "SELECT_TRAY", "CAPTURE", "FILL", "PLAN", "PICK", "PLACE", "WEIGH"]
STATES = ["IDLE", *CYCLE, "PAUSED", "FAULT", "ESTOP"]
RUNNING = list(CYCLE)                  # states in which the cell may move
MOTION = ["HOME", "PICK", "PLACE"]     # states that command the gantry and gripper

# (trigger, source(s), destination): every transition the controller can make.
TRANSITIONS: list[tuple[str, str | list[str], str]] = [
    ("start", "IDLE", "HOME"),
    ("homed", "HOME", "SELECT_TRAY"),
    ("finish", "HOME", "IDLE"),
    ("pause", "HOME", "PAUSED"),
    ("resume", "PAUSED", "HOME"),
    ("stop", "PAUSED", "IDLE"),
    ("selected", "SELECT_TRAY", "CAPTURE"),
    ("captured", "CAPTURE", "FILL"),
    ("recapture", "FILL", "CAPTURE"),
    ("filled", "FILL", "PLAN"),
    ("planned", "PLAN", "PICK"),
    ("abort", "PLAN", "HOME"),
    ("picked", "PICK", "PLACE"),
    ("placed", "PLACE", "WEIGH"),
    ("weighed", "WEIGH", "HOME"),
    ("fault", [*RUNNING, "PAUSED"], "FAULT"),
    ("estop", [s for s in STATES if s != "ESTOP"], "ESTOP"),
    ("reset", ["FAULT", "ESTOP"], "IDLE"),
]


def transition_dicts() -> list[dict[str, object]]:
    return [{"trigger": t, "source": s, "dest": d} for t, s, d in TRANSITIONS]
