"""Result objects -> plain Python for JSON, in one place.

Results (the emulator's run, the RSI server's statistics, the benchmarks) are frozen
dataclasses; :func:`to_plain` turns them, and anything they hold, into what :mod:`json` writes:
a dataclass becomes a dict of its fields in declaration order, an Enum its value, a Path its
string, numpy arrays lists, numpy scalars numbers, tuples lists and non-finite floats None.
Every ``--summary-json`` and ``--json`` goes through it (``cli/common.py``: ``to_json``).
"""

from __future__ import annotations

from .core.plain import to_plain

__all__ = ["to_plain"]
