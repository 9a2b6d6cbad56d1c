"""Sane ranges for every number a user gives, checked before anything is allocated or computed.

One rule per quantity, shared by the facility loader (core/model/validate.py), the pipeline and aligner, `analyze`
and the nodes' parameter validation, so a value is refused with the same words wherever it is given. The ranges
are wide (a 1 kg table on rubber pads to a 100 000 t foundation block, sensors up to 20 kHz) but finite: beyond
them the arithmetic overflows (a mass of 1e308 kg), a buffer no machine holds is allocated (rate_hz 1e9), a timer
period overflows ROS's nanoseconds, or a file takes minutes to parse. Memory is bounded per buffer
(`MAX_BUFFER_BYTES`): a window, the aligner's delay budget, the identifier's backlog.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from ..topics import absolute
from .errors import ConfigError


@dataclass(frozen=True)
class Limit:
    """An accepted range [low, high] (low excluded unless `low_inclusive`) of a quantity in `unit`."""

    low: float
    high: float
    unit: str
    low_inclusive: bool = True

    def problem(self, value: float) -> str | None:
        """Why `value` is out of range (one phrase), or None."""
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            return f"must be a finite number, got {value!r}"
        below = value < self.low or (value == self.low and not self.low_inclusive)
        if below or value > self.high:
            return f"must lie in {self.text()}, got {value:g} {self.unit}".rstrip()
        return None

    def text(self) -> str:
        lo = "[" if self.low_inclusive else "("
        return f"{lo}{self.low:g}, {self.high:g}] {self.unit}".rstrip()

    def check(self, value: float, name: str) -> float:
        """`value` as a float, or ConfigError '<name> must lie in ...'."""
        why = self.problem(value)
        if why:
            raise ConfigError(f"{name} {why}")
        return float(value)


# --- facility files --------------------------------------------------------------------------------------------
MAX_FACILITY_BYTES = 1 << 20  # 1 MiB: a facility of 1000 supports is about 150 kB
MAX_PARTS = 1000  # bodies, supports
MAX_SENSORS = 64  # per list (block, floor); each one is a subscription and 3 channels
MAX_NAME_CHARS = 200
BODY_MASS_KG = Limit(0.0, 1e8, "kg", low_inclusive=False)
LENGTH_M = Limit(0.0, 1e3, "m", low_inclusive=False)  # box sides, cylinder radius and height
POSITION_M = Limit(-1e3, 1e3, "m")  # any coordinate in the facility frame
INERTIA_KGM2 = Limit(-1e14, 1e14, "kg·m²")  # products of inertia may be negative
STIFFNESS_N_PER_M = Limit(0.0, 1e12, "N/m")
DAMPING_NS_PER_M = Limit(0.0, 1e11, "N·s/m")
ANGLE_DEG = Limit(-360.0, 360.0, "deg")
GRAVITY_M_S2 = Limit(0.0, 100.0, "m/s²", low_inclusive=False)
FOUNDATION_MASS_KG = Limit(0.0, 1e10, "kg", low_inclusive=False)
FOUNDATION_STIFFNESS_N_PER_M = Limit(0.0, 1e14, "N/m", low_inclusive=False)
FREQUENCY_HZ = Limit(0.0, 1e5, "Hz", low_inclusive=False)  # requirement frequencies, test band edges
LEVEL_DB = Limit(-300.0, 300.0, "dB")
MODE_FREQUENCY_HZ = Limit(1e-3, 1e4, "Hz")  # what the assembled model predicts: else a unit mistake

# --- streams: sensors, windows, buffers --------------------------------------------------------------------------
RATE_HZ = Limit(0.0, 20_000.0, "Hz", low_inclusive=False)
WINDOW_S = Limit(0.0, 86_400.0, "s", low_inclusive=False)
OVERLAP = Limit(0.0, 0.95, "")  # above 0.95 a window every few samples: identification never keeps up
DELAY_S = Limit(0.0, 600.0, "s")  # how long a live stream waits for a late sensor
BACKLOG_S = Limit(0.0, 86_400.0, "s", low_inclusive=False)
PERIOD_S = Limit(0.0, 86_400.0, "s", low_inclusive=False)  # timers and timeouts (ROS counts them in int64 ns)
DURATION_S = Limit(0.0, 1e8, "s", low_inclusive=False)  # a simulation or a recording: about 3 years
QOS_DEPTH = Limit(0, 100_000, "")
MAX_BUFFER_BYTES = 512 << 20


def check_buffer(rows: float, channels: int, what: str, hint: str) -> None:
    """ConfigError if `rows` x `channels` float64 values exceed MAX_BUFFER_BYTES; `what` names the buffer (e.g.
    'a 3600 s window at 1000 Hz'), `hint` says what to change."""
    size = float(rows) * channels * 8
    if not size <= MAX_BUFFER_BYTES:
        shown = f"{size / 2**30:.3g} GiB" if size >= 2**30 else f"{size / 2**20:.0f} MiB"
        raise ConfigError(f"{what} holds {rows:.3g} rows x {channels} channels = {shown}, more than the "
                          f"{MAX_BUFFER_BYTES >> 20} MiB a buffer may take; {hint}")


def check_stream(rate_hz: float, channels: int, *, max_delay_s: float | None = None,
                 backlog_s: float | None = None, names: dict[str, str] | None = None) -> None:
    """The ranges of a live sensor stream's buffers for `channels` columns (3 per sensor): the aligner's delay
    budget (twice max_delay_s of rows), the identifier's backlog (the window and its buffer: core/settings.py).
    `names` maps 'rate_hz', 'max_delay_s', 'backlog_s' to the option or parameter names the user knows."""
    name = {"rate_hz": "rate_hz", "max_delay_s": "max_delay_s", "backlog_s": "max_backlog_s", **(names or {})}
    rate = RATE_HZ.check(rate_hz, name["rate_hz"])
    if max_delay_s is not None:
        delay = DELAY_S.check(max_delay_s, name["max_delay_s"])
        check_buffer(2 * math.ceil(delay * rate) + 64, channels, f"the aligner's buffer for {delay:g} s of delay",
                     f"lower {name['max_delay_s']}")
    if backlog_s is not None:
        backlog = BACKLOG_S.check(backlog_s, name["backlog_s"])
        check_buffer(backlog * rate, channels, f"a backlog of {backlog:g} s", f"lower {name['backlog_s']}")


# --- ROS names ---------------------------------------------------------------------------------------------------
MAX_TOPIC_CHARS = 247  # rmw's limit for a fully qualified topic name (255 less the DDS prefix)
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def topic_problem(name: str) -> str | None:
    """Why `name` is not a ROS 2 topic name (one phrase), or None: absolute (`/a/b`) or relative to the node's
    namespace (`a/b`), and then the rules of rmw's validate_full_topic_name: tokens of ASCII letters, digits and
    '_' not starting with a digit, no empty token ('//' or a trailing '/'), at most 247 characters."""
    if not isinstance(name, str) or not name:
        return "must be a non-empty topic name such as a/b or /a/b"
    full = absolute(name)
    if len(full) > MAX_TOPIC_CHARS:
        return f"is {len(full)} characters long, more than the {MAX_TOPIC_CHARS} ROS allows"
    if full == "/":
        return "must name a topic, not only '/'"
    for token in full[1:].split("/"):
        if not token:
            return "must not contain '//' or end with '/'"
        if not _TOKEN.fullmatch(token):
            bad = next((c for c in token if not (c.isascii() and (c.isalnum() or c == "_"))), None)
            if bad is not None:
                return f"may hold only ASCII letters, digits, '_' and '/', not {bad!r}"
            return f"has a part {token!r} starting with a digit"
    return None
