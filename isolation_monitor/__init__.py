"""isolation_monitor: rigid-body isolation model, operational modal identification and diagnostics."""

__version__ = "0.1.0"
