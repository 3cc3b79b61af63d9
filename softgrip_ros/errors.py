"""The package's one exception family: every user-facing failure is a SoftgripError."""


class SoftgripError(Exception):
    """Base of every error this package raises on purpose; its message is one readable line."""


class ConfigError(SoftgripError):
    """A parameter, rig description or command-line value is invalid; the message names it."""


class UnobservableError(SoftgripError):
    """A quantity cannot be recovered from the given measurements in this geometry."""
