"""diagnostic_aggregator analyzers for the isolation_monitor statuses, generated for the namespaces that run a
suite, so two facilities (or a simulation beside a facility) never share a group.

    python -m isolation_monitor.ros.analyzers [NAMESPACE ...] > analyzers.yaml

The status names come from `status_names.py` (their one home): `<ns>/deviation_monitor: <task>`. Each namespace
gets its own group (`Isolation monitor /lab1`) whose regexes are anchored on that namespace's prefix, so a
simulated ERROR in /sim never turns /lab1's group red. The launch file writes this file for its `namespace`
argument and starts the aggregator with its outputs remapped into the namespace (`<ns>/diagnostics_agg`);
`isolation-monitor up --analyzers FILE` writes it for its namespace. config/diagnostic_analyzers.yaml is the
root namespace's (test/test_package.py checks it is exactly `render(["/"])`).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..status_names import (
    DIAGNOSIS_STATUS_NAME,
    EFFECTIVENESS_STATUS_NAME,
    IDENTIFIER_STATUS_NAME,
    INTERLOCK_STATUS_NAME,
    ISOLATION_STATUS_NAME,
    MODE_STATUS_PREFIX,
    SENSOR_STATUS_PREFIX,
    namespace_prefix,
)

# (key, path, exact names, name prefixes): every status the suite publishes falls into exactly one
GROUPS: tuple[tuple[str, str, tuple[str, ...], tuple[str, ...]], ...] = (
    ("interlock", "Interlock", (INTERLOCK_STATUS_NAME,), ()),
    ("isolation", "Isolation", (ISOLATION_STATUS_NAME, DIAGNOSIS_STATUS_NAME, EFFECTIVENESS_STATUS_NAME), ()),
    ("modes", "Modes", (), (MODE_STATUS_PREFIX,)),
    ("sensors", "Sensors", (), (SENSOR_STATUS_PREFIX,)),
    ("identifier", "Identifier", (IDENTIFIER_STATUS_NAME,), ()),
)
TIMEOUT_S = 5.0  # a group goes STALE when its statuses stop for this long
_SPECIAL = set(r".^$|?*+()[]{}\\")


def _escape(text: str) -> str:
    """`text` as a literal in both Python's and C++ std::regex (ECMAScript) syntax."""
    return "".join(f"\\{c}" if c in _SPECIAL else c for c in text)


def _normalise(namespace: str) -> str:
    return "/" + namespace.strip("/")


def group_key(namespace: str) -> str:
    """The parameter key of a namespace's group: `isolation_monitor` in the root, `isolation_monitor_lab1`."""
    ns = namespace.strip("/").replace("/", "_")
    return f"isolation_monitor_{ns}" if ns else "isolation_monitor"


def analyzers(namespaces: Sequence[str] = ("/",)) -> dict[str, Any]:
    """The aggregator's parameters: one AnalyzerGroup per namespace, regexes anchored on its prefix."""
    params: dict[str, Any] = {"path": "Facility"}
    for namespace in dict.fromkeys(_normalise(n) for n in namespaces):
        prefix = _escape(namespace_prefix(namespace))
        subs = {}
        for key, path, names, prefixes in GROUPS:
            regex = [f"^{prefix}{_escape(n)}$" for n in names] + [f"^{prefix}{_escape(p)}.*$" for p in prefixes]
            subs[key] = {"type": "diagnostic_aggregator/GenericAnalyzer", "path": path, "regex": regex,
                         "timeout": TIMEOUT_S}
        title = "Isolation monitor" + ("" if namespace == "/" else f" {namespace}")
        params[group_key(namespace)] = {"type": "diagnostic_aggregator/AnalyzerGroup", "path": title,
                                        "analyzers": subs}
    return {"/**/analyzers": {"ros__parameters": params}}


HEADER = """\
# diagnostic_aggregator analyzers for the isolation_monitor statuses, written by
# `python -m isolation_monitor.ros.analyzers {args}` (ros/analyzers.py): one group per namespace, each matching
# only its own namespace's statuses (`<ns>/deviation_monitor: <task>`, status_names.py), so rqt_robot_monitor shows
# every facility (and a simulation) apart, each group at its worst level. A group goes STALE when its statuses stop
# for `timeout` s. The launch file writes this for its `namespace` argument; `isolation-monitor up --analyzers FILE`
# for its namespace.
"""


def render(namespaces: Sequence[str] = ("/",)) -> str:
    """The analyzers YAML file for `namespaces`."""
    import yaml

    text = yaml.safe_dump(analyzers(namespaces), sort_keys=False, width=120, default_flow_style=None)
    return HEADER.format(args=" ".join(_normalise(n) for n in namespaces)) + text


def write(path: str | Path, namespaces: Sequence[str] = ("/",)) -> Path:
    """Write the analyzers file for `namespaces` to `path`; returns it."""
    out = Path(path)
    out.write_text(render(namespaces), encoding="utf-8")
    return out


def groups_of(name: str, params: dict[str, Any]) -> list[str]:
    """The `<group>/<analyzer>` keys whose regexes match status `name` (how a test checks a document)."""
    import re

    hits = []
    for gkey, group in params.items():
        if not isinstance(group, dict):
            continue
        for akey, analyzer in group["analyzers"].items():
            if any(re.search(r, name) for r in analyzer["regex"]):
                hits.append(f"{gkey}/{akey}")
    return hits


if __name__ == "__main__":
    sys.stdout.write(render(sys.argv[1:] or ["/"]))
