"""Exceptions raised by this project; all derive from :class:`HqpError`."""


class HqpError(Exception):
    """Base class of every error this package raises on purpose."""


class ScenarioError(HqpError):
    """A scenario file (or a ``--set`` override) is invalid.

    The message is a single line naming the file, the dotted field and the value.
    """


class UsageError(HqpError):
    """A command-line option or environment variable is invalid (the CLI exits 2)."""


class ModelError(HqpError):
    """The robot model could not be built (missing asset, bad URDF)."""


class SolverError(HqpError):
    """A QP of the hierarchy failed; the cycle's joint velocity is not usable."""

    def __init__(self, level: str, status: str) -> None:
        super().__init__(f"QP level '{level}' failed: {status}")
        self.level = level
        self.status = status
