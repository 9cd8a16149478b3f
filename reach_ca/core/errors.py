"""The exceptions the core raises: one small hierarchy, so callers can catch by meaning."""

__all__ = ["ReachCaError", "InvalidInput", "SolverFailure"]


class ReachCaError(Exception):
    """Base class of every error reach_ca raises on purpose."""


class InvalidInput(ReachCaError, ValueError):
    """A value crossing into the core was malformed; the message says what and what was expected."""


class SolverFailure(ReachCaError, RuntimeError):
    """The convex solver returned no usable solution (error, or a status we cannot trust)."""
