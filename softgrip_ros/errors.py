"""The package's one exception family: every user-facing failure is a SoftgripError."""


class SoftgripError(Exception):
    """Base of every error this package raises on purpose; its message is one readable line."""


class ConfigError(SoftgripError):
    """A parameter, rig description or command-line value is invalid; the message names it."""


class UnobservableError(SoftgripError):
    """A quantity cannot be recovered from the given measurements in this geometry."""


class DeviceError(SoftgripError):
    """A device link failed: an I2C transfer, a serial port, a device that went away.

    ``errno`` is the operating system's error number when there is one (121, EREMOTEIO, and 5,
    EIO, are what motor noise on I2C wires produces), else None.
    """

    def __init__(self, message: str, errno: int | None = None) -> None:
        super().__init__(message)
        self.errno = errno
