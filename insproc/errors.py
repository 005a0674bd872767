"""User-facing errors.

An :class:`InsprocError` carries one line that names the file, the problem and the fix. The CLI
prints it without a traceback and exits with status 2. Anything else escaping is a bug.
"""


class InsprocError(Exception):
    """A problem with the user's input or options, explained in one line."""


class LogFormatError(InsprocError):
    """The file is not a log insproc can read, or it lacks a stream the command needs."""


class FilterDivergedError(InsprocError):
    """The estimator detected a numerical failure (covariance not positive definite, NaN state)."""
