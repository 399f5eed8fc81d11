"""Offline fixed-step simulator of the paper's positioning and tracking tasks."""

from .scenario import Scenario, build_scenario
from .simulator import SimResult, simulate

__all__ = ["Scenario", "SimResult", "build_scenario", "simulate"]
