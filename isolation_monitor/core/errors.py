"""Error types a user can act on: each carries one line saying what is wrong and where."""

from __future__ import annotations


class IsolationMonitorError(ValueError):
    """Base of every error caused by user input (files, parameters, data); shown as one line, exit 2."""


class FacilityError(IsolationMonitorError):
    """A facility description is invalid; names the file and the key path of the offending value."""

    def __init__(self, message: str, *, source: str | None = None, key: str | None = None) -> None:
        self.source = source
        self.key = key
        self.detail = message
        where = ": ".join(part for part in (source, key) if part)
        super().__init__(f"{where}: {message}" if where else message)


class DataError(IsolationMonitorError):
    """Measured data cannot be used as given (shape, rate, too short, unobservable)."""


class ConfigError(IsolationMonitorError):
    """A parameter or option has a value that cannot be used."""
