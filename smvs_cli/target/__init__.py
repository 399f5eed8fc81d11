"""The target on the cell's monitor (``smvs target show``): a page that draws the four markers
at their physical size and moves them by the runner's circle law, and its HTTP server.

Importing this package is cheap (standard library only): the runner may start the server in a
thread or another process. :mod:`.layout` (numpy) builds the page's numbers from the configs.
"""

from __future__ import annotations

from .screen import ScreenConfig, load_screen
from .server import FrameSummary, TargetServer, reset_target, start_target, target_status

__all__ = [
    "FrameSummary",
    "ScreenConfig",
    "TargetServer",
    "load_screen",
    "reset_target",
    "start_target",
    "target_status",
]
