"""Names of the /diagnostics statuses, defined once: the nodes, `analyze`, results bags and reports all use these.

A status name is `isolation_monitor: <what>`; consumers (diagnostic_aggregator, dashboards, tests) match on them,
so they never change between versions.
"""

PREFIX = "isolation_monitor"
ISOLATION_STATUS_NAME = f"{PREFIX}: isolation"
DIAGNOSIS_STATUS_NAME = f"{PREFIX}: diagnosis"
EFFECTIVENESS_STATUS_NAME = f"{PREFIX}: isolation effectiveness"
IDENTIFIER_STATUS_NAME = f"{PREFIX}: identifier"
INTERLOCK_STATUS_NAME = f"{PREFIX}: interlock"
MODE_STATUS_PREFIX = f"{PREFIX}: mode "
SENSOR_STATUS_PREFIX = f"{PREFIX}: sensor "


def mode_status_name(index: int, label: str) -> str:
    """`isolation_monitor: mode 1 (pitch)`: predicted mode `index` (1-based) and its label."""
    return f"{MODE_STATUS_PREFIX}{index} ({label})"


def sensor_status_name(sensor: str) -> str:
    """`isolation_monitor: sensor A3`."""
    return f"{SENSOR_STATUS_PREFIX}{sensor}"
