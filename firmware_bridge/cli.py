"""`cellctl bridge scale|gripper|gantry|camera ...`: one device bridge per process."""

from __future__ import annotations

import argparse

from cellctl.subcommands import add_table, run_table

TABLE = {
    "scale": ("firmware_bridge.scale.process", "an A&D EK-i/EW-i scale over RS-232C (pyserial)"),
    "gripper": ("firmware_bridge.gripper.process",
                "the Dynamixel XM430 gripper over Protocol 2.0 (dynamixel-sdk)"),
    "gantry": ("firmware_bridge.gantry.process",
               "the X/Y/Z CiA 402 gantry over CANopen (canopen on python-can)"),
    "camera": ("firmware_bridge.camera.process", "the RGB-D camera (sim or RealSense backend)"),
}


def configure(parser: argparse.ArgumentParser) -> None:
    add_table(parser, TABLE)


def run(args: argparse.Namespace) -> int:
    return run_table(args, TABLE)
