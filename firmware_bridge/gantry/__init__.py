"""Gantry bridge: X/Y/Z CiA 402 drives in profile position mode over CANopen."""
