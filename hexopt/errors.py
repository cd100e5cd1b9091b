"""Exception hierarchy of hexopt.

Every error a user can cause subclasses :class:`HexoptError` and a built-in
(``ValueError`` for bad values), so callers may catch either.
"""


class HexoptError(Exception):
    """Base class of all hexopt errors."""


class ParameterError(HexoptError, ValueError):
    """A model or gait parameter is invalid.

    Parameters
    ----------
    name : str
        Dotted name of the offending parameter, e.g. ``"m"`` or ``"feet[1].e1"``.
    value : object
        The value that was given.
    allowed : str
        What would have been accepted.
    """

    def __init__(self, name, value, allowed):
        self.name, self.value, self.allowed = name, value, allowed
        super().__init__(f"{name} = {value!r} is invalid: {allowed}")


class ProblemError(HexoptError, ValueError):
    """A problem file or command-line override is invalid (exit status 2)."""


class SolveError(HexoptError, RuntimeError):
    """A solve failed in a way that leaves no result to report (exit status 1)."""


class SchedulerError(ProblemError):
    """The dask scheduler given on the command line cannot be reached (exit status 2)."""
