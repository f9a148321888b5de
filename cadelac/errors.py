"""Named exceptions. The CLI maps every ``CadelacError`` to a clear message and exit code 2."""


class CadelacError(Exception):
    """Base class of every error caused by user input or files (not a programming bug)."""


class ConfigError(CadelacError):
    """An invalid configuration value (range, type, unknown key)."""


class DatasetError(CadelacError):
    """A dataset file that is missing, truncated, foreign or of the wrong schema."""


class RunDirError(CadelacError):
    """A run directory that exists when it must not, or lacks what it must hold."""


class UnknownRobotError(ConfigError):
    """A robot name that is not in the registry."""
