"""Errors a user can cause: each carries one clear line and the process exit code."""


class UserError(Exception):
    """A mistake in user input (file, field, argument). Reported as one line, no traceback."""

    exit_code = 1


class ConfigError(UserError):
    """A bad scenario or deployment file: exit code 2."""

    exit_code = 2


class GeometryFault(RuntimeError):
    """Degenerate sensing geometry (coincident agents, a 3D neighbour inside its ball).

    Raised instead of ever producing a NaN in the law.
    """
