"""Scheduling policy and SCHED_FIFO priority of the runner's threads (Linux)."""

from __future__ import annotations

import os
from typing import Any

__all__ = ["set_thread_priority", "thread_sched"]


def thread_sched(tid: int = 0) -> dict[str, Any]:
    """Scheduling policy and priority of thread ``tid`` (0: the calling one; Linux TIDs)."""
    if not hasattr(os, "sched_getscheduler"):
        return {"policy": "unknown", "priority": None}
    try:
        pol = os.sched_getscheduler(tid)
        prio = os.sched_getparam(tid).sched_priority
    except OSError as exc:
        return {"policy": "unknown", "priority": None, "error": str(exc)}
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    return {"policy": names.get(pol, str(pol)), "priority": prio}


def set_thread_priority(priority: int) -> dict[str, Any]:
    """Try SCHED_FIFO ``priority`` for the calling thread (never raises); return what it got,
    with ``warning`` set when the OS refused."""
    warning = None
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            why = getattr(exc, "strerror", None) or exc
            warning = f"SCHED_FIFO {priority} refused ({why}); running with normal priority"
    return {**thread_sched(0), "requested": priority, "warning": warning}
