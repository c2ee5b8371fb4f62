"""Durable data: every grasp is a labelled sample in an SQLite store."""
