"""Watching logs and the live bus in Rerun."""
