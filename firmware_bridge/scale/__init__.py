"""A&D EK-i / EW-i tray scale bridge (RS-232C via pyserial)."""
