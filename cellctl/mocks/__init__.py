"""Scriptable mock devices behind the real LCM channels, in-process (memq) or as `cellctl mock`."""
