"""A run's window settings, validated once: window length, overlap, the sensors' rate, and what follows from them.

Every driver builds one: `analyze` and `calibrate` from their options, the identifier node from its parameters,
the pipeline, worker and stream from what they are given. `labels` name the values as the user gave them
(`--window`, `window_s`), so a refusal reads the same in every driver. The window step has one definition here:
a whole number of samples (`hop_n`), so `step_s` is what the pipeline really advances, and the diagnosis'
false-alarm calibration and the archive's window counts use that same number.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from . import limits
from .errors import ConfigError

MIN_WINDOW_SAMPLES = 64  # fewer samples than this per window cannot hold a rigid-body mode's correlations
LABELS = ("window_s", "overlap", "rate_hz")


def check_window(window_s: float, overlap: float, labels: tuple[str, str, str] = LABELS) -> tuple[float, float]:
    """The window length and overlap as floats, or ConfigError in the user's words (`labels`)."""
    return limits.WINDOW_S.check(window_s, labels[0]), limits.OVERLAP.check(overlap, labels[1])


def check_options(window_s: float | None, overlap: float | None, rate_hz: float | None,
                  labels: tuple[str, str, str]) -> None:
    """The settings a command's options give (None: not given, the default or the recording's applies later),
    refused before any work with the same rules as `RunSettings`."""
    if window_s is not None:
        limits.WINDOW_S.check(window_s, labels[0])
    if overlap is not None:
        limits.OVERLAP.check(overlap, labels[1])
    if rate_hz is not None:
        limits.RATE_HZ.check(rate_hz, labels[2])


@dataclass(frozen=True)
class RunSettings:
    """Window length (s), overlap (fraction), sample rate (Hz); `channels` (columns per row: 3 per sensor, block
    and floor) sizes the window buffer that is checked against `limits.MAX_BUFFER_BYTES` (0: not checked)."""

    window_s: float = 600.0
    overlap: float = 0.5
    rate_hz: float = 200.0
    channels: int = 0
    labels: tuple[str, str, str] = field(default=LABELS, compare=False, repr=False)

    def __post_init__(self) -> None:
        window_s, overlap = check_window(self.window_s, self.overlap, self.labels)
        object.__setattr__(self, "window_s", window_s)
        object.__setattr__(self, "overlap", overlap)
        object.__setattr__(self, "rate_hz", limits.RATE_HZ.check(self.rate_hz, self.labels[2]))
        w, r = self.labels[0], self.labels[2]
        if self.window_n < MIN_WINDOW_SAMPLES:
            raise ConfigError(f"{w} x {r} = {self.window_s * self.rate_hz:g} samples; at least "
                              f"{MIN_WINDOW_SAMPLES} are needed (a longer {w} or a higher {r})")
        if self.channels:
            limits.check_buffer(self.window_n, self.channels, f"a {self.window_s:g} s window at {self.rate_hz:g} Hz",
                                f"use a shorter {w} or a lower {r}")

    @property
    def window_n(self) -> int:
        """Samples per window."""
        return round(self.window_s * self.rate_hz)

    @property
    def hop_n(self) -> int:
        """Samples from one window's start to the next's (at least 1)."""
        return max(1, round(self.window_n * (1.0 - self.overlap)))

    @property
    def step_s(self) -> float:
        """Seconds from one window's start to the next's: `hop_n` samples, the one window step of the product."""
        return self.hop_n / self.rate_hz

    def expected_windows(self, duration_s: float) -> int:
        """How many whole windows `duration_s` of data gives."""
        return max(int((duration_s - self.window_s) // self.step_s) + 1, 0)
