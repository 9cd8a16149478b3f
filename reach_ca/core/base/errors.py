"""The exceptions the core raises: one small hierarchy, so callers can catch by meaning."""

from contextlib import contextmanager

__all__ = ["ReachCaError", "InvalidInput", "SolverFailure", "read_as_invalid_input"]


class ReachCaError(Exception):
    """Base class of every error reach_ca raises on purpose."""


class InvalidInput(ReachCaError, ValueError):
    """A value crossing into the core was malformed; the message says what and what was expected."""


class SolverFailure(ReachCaError, RuntimeError):
    """The convex solver returned no usable solution (error, or a status we cannot trust)."""


@contextmanager
def read_as_invalid_input(what: str):
    """Around reading a file a user named: whatever the reading raises (a missing file, bad YAML,
    a key of the wrong type) becomes InvalidInput naming `what`, so one except clause serves."""
    try:
        yield
    except InvalidInput:
        raise
    except (OSError, TypeError, ValueError, KeyError, AttributeError) as exc:
        raise InvalidInput(f"{what}: {type(exc).__name__}: {exc}") from exc
