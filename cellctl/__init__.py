"""cellctl: the controller of a food-packing robot cell that learns to pick a target mass."""

__version__ = "0.1.0"
