"""Dynamixel XM430-W350 gripper bridge (Protocol 2.0 via dynamixel-sdk)."""
