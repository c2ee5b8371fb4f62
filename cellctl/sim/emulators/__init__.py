"""Device emulators: the simulator's side of each wire (serial ptys, slcan, camera)."""
