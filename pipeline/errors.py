"""The project's exceptions. The CLI turns each into one line on stderr and a non-zero exit.

Every class also inherits the builtin it refines, so callers outside the project can catch
`ValueError` or `OSError` as usual.
"""
from __future__ import annotations


class PipelineError(Exception):
    """Base of every error the project raises on purpose. `exit_code` is the CLI status."""

    exit_code = 1


class ConfigError(PipelineError, ValueError):
    """A job config that cannot be used. `problems` holds one line per problem."""

    exit_code = 2

    def __init__(self, problems: list[str] | str):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("\n".join(self.problems))


class InputFileError(PipelineError, OSError):
    """A data file (control net, point grid, mesh, scan) that is missing or malformed."""

    exit_code = 2


class GeometryError(PipelineError, ValueError):
    """A geometric computation that cannot proceed (bad seed, degenerate patch, no convergence)."""


class DeviceError(PipelineError, OSError):
    """A cutter or laser that cannot be reached or reported a fault."""
