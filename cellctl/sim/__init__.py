"""The simulated cell: granular food in two trays behind the same wires as the hardware."""
