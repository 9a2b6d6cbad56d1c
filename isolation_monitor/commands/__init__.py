"""Subcommands of the isolation-monitor CLI (see isolation_monitor.cli)."""
