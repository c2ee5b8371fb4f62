"""Camera bridge: RGB-D frames on trigger from a pluggable backend (sim, RealSense)."""
