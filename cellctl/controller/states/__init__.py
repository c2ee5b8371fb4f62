"""One module per state: a small class with on_enter / run (a non-blocking tick) / on_exit."""
