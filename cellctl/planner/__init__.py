"""The planner: candidates, scorers and selection rules, composed by `Planner`."""

from cellctl.planner.planner import Plan, PlanError, Planner

__all__ = ["Plan", "PlanError", "Planner"]
