"""Deployment: the process table, systemd units, installation."""
