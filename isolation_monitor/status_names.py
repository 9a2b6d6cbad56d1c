"""Names of the /diagnostics statuses, defined once: the nodes, `analyze`, results bags, reports and the
diagnostic_aggregator configuration (`ros/analyzers.py`) all use these.

A status name is `<node name>: <task>`, as ros/diagnostics' diagnostic_updater writes it (`deviation_monitor:
isolation`), with the node's default name: a node renamed by a launch file keeps its statuses' names, so
consumers and aggregator groups do not depend on renames. A node in a namespace puts it before the name
(`lab1/deviation_monitor: isolation`, `in_namespace`): /diagnostics is one topic for the whole graph, and the
namespace is what keeps two facilities (or a simulation beside a facility) apart in it. `hardware_id` is the
facility's name (`<facility>/<sensor>` for a sensor).
"""

MONITOR_NODE = "deviation_monitor"  # the deviation_monitor node's default name (ros/monitor_node.py)
IDENTIFIER_NODE = "modal_identifier"  # the modal_identifier node's default name (ros/identifier_node.py)


def status_name(node: str, task: str) -> str:
    """`<node>: <task>`, diagnostic_updater's form."""
    return f"{node}: {task}"


ISOLATION_STATUS_NAME = status_name(MONITOR_NODE, "isolation")
DIAGNOSIS_STATUS_NAME = status_name(MONITOR_NODE, "diagnosis")
EFFECTIVENESS_STATUS_NAME = status_name(MONITOR_NODE, "isolation effectiveness")
INTERLOCK_STATUS_NAME = status_name(MONITOR_NODE, "interlock")
IDENTIFIER_STATUS_NAME = status_name(IDENTIFIER_NODE, "input")
MODE_STATUS_PREFIX = status_name(MONITOR_NODE, "mode ")
SENSOR_STATUS_PREFIX = status_name(MONITOR_NODE, "sensor ")


def mode_status_name(index: int, label: str) -> str:
    """`deviation_monitor: mode 1 (pitch)`: predicted mode `index` (1-based) and its label."""
    return f"{MODE_STATUS_PREFIX}{index} ({label})"


def sensor_status_name(sensor: str) -> str:
    """`deviation_monitor: sensor A3`."""
    return f"{SENSOR_STATUS_PREFIX}{sensor}"


def task_of(name: str) -> str:
    """The task part of a status name (`isolation` of `lab1/deviation_monitor: isolation`)."""
    return name.split(": ", 1)[-1]


def namespace_prefix(namespace: str) -> str:
    """What a node in `namespace` puts before its statuses' names: `lab1/` ('' in the root namespace)."""
    ns = namespace.strip("/")
    return f"{ns}/" if ns else ""


def in_namespace(name: str, namespace: str) -> str:
    """The name a node in `namespace` publishes status `name` under (`lab1/deviation_monitor: isolation`)."""
    return namespace_prefix(namespace) + name


# Keys of the status values an interlock decision rests on, defined once: the identifier writes `DATA_AGE_KEY` and
# the monitor reads it (a key spelt differently on one side would read as "no sensor data" or, worse, be ignored);
# every status from simulated data carries `SIMULATED_KEY` 'true'; the interlock status carries the others.
DATA_AGE_KEY = "data age (s)"  # seconds since a block sensor last delivered ('' before any)
SIMULATED_KEY = "simulated"  # 'true' / 'false'
ISOLATION_OK_KEY = "isolation_ok"  # the interlock status' value, 'true' / 'false'
REASON_KEY = "reason"  # why the interlock is what it is
PERIOD_KEY = "period (s)"  # interlock_period_s
DEADLINE_KEY = "deadline (s)"  # interlock_deadline_s
DUPLICATE_NODES_KEY = "duplicate node names"  # node names held twice in the monitor's namespace ('' when none)
