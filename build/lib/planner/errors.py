"""The planner's errors: one base class, so a caller can catch every planner failure at once.

``PlannerError`` derives from ``ValueError`` because each of its subclasses
reports input or a request the planner cannot honour.
"""

from __future__ import annotations


class PlannerError(ValueError):
    """Base of every error the planner raises on purpose."""


class PlanCancelled(PlannerError):
    """``should_stop`` ended planning before any candidate existed."""


class PlanFileError(PlannerError):
    """A plan file that cannot be used (its text says which field and why)."""


class WarmStartError(PlannerError):
    """Initial control points passed to the planner that do not fit the mission's start or segments."""


class ReplanError(PlannerError):
    """Bad replanning input (settings, map, switch time): the message names what is wrong."""
