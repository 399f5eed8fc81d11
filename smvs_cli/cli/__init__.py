"""Typer command-line apps."""
