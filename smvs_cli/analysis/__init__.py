"""Offline analysis of logged runs: metrics (pure), figures (matplotlib, lazy), reproduce."""
