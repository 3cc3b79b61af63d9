"""The package's one exception family: every user-facing failure is a SoftgripError."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
import functools
from pathlib import Path
from typing import Any, TypeVar

Loader = TypeVar('Loader', bound=Callable[..., Any])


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


def one_line(text: str, limit: int = 160) -> str:
    """Return ``text`` on one line (whitespace runs collapsed), cut to ``limit`` characters."""
    # A file's \ud800 escape is a lone surrogate in the message, which no terminal can print.
    flat = ' '.join(str(text).encode('utf-8', 'backslashreplace').decode('utf-8').split())
    return flat if len(flat) <= limit else flat[:limit - 3] + '...'


@contextmanager
def reading(source: str | Path, what: str) -> Iterator[None]:
    """Make whatever a broken ``source`` makes its reader raise one ConfigError naming it.

    Around the reading of a user's file or bag: every reader's own checks raise SoftgripError
    lines already, and anything else raised there (a parser's TypeError on a value of the wrong
    kind, a decoder's error on a corrupt message, a too deeply nested document) says that the
    file is not what it should be. Their messages are made one line.
    """
    try:
        yield
    except SoftgripError as exc:
        if '\n' in str(exc):
            exc.args = (one_line(str(exc), 400),)
        raise
    except RecursionError:
        raise ConfigError(f'{source}: nested too deeply to be a {what}') from None
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as exc:  # noqa: BLE001 - the file is at fault: said in one line
        raise ConfigError(f'{source}: not a readable {what} ({type(exc).__name__}: '
                          f'{one_line(str(exc), 120)})') from None


def reads(what: str) -> Callable[[Loader], Loader]:
    """Decorate a loader whose first argument is the path it reads: see :func:`reading`."""
    def decorate(load: Loader) -> Loader:
        @functools.wraps(load)
        def loader(path: Any, *args: Any, **kwargs: Any) -> Any:
            with reading(path, what):
                return load(path, *args, **kwargs)
        return loader  # type: ignore[return-value]
    return decorate
