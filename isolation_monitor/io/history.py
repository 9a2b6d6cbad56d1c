"""Persistent history of identified windows and diagnoses (SQLite, stdlib), so trends survive restarts.

One file per facility. Every window is stored compactly (modes with uncertainties and shapes, the per-sensor
quality facts); `restore(diagnoser, history)` replays the stored windows through `Diagnoser.observe`, which
rebuilds the baseline and the EWMA/CUSUM charts exactly as they were, without re-running any localisation.
Writes are committed per window (WAL journal), so a crash loses at most the window being written.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np

from ..core.errors import IsolationMonitorError
from ..core.monitor.diagnoser import Diagnoser
from ..core.monitor.diagnosis import Diagnosis
from ..core.results import ChannelQuality, DataQuality, IdentifiedMode, WindowResult

SCHEMA_VERSION = "1"


class HistoryError(IsolationMonitorError):
    """The history file cannot be used (unreadable, another facility's, or a newer schema)."""


def _num(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _val(x: float | None) -> float:
    return float("nan") if x is None else float(x)


def window_to_json(window: WindowResult) -> tuple[str, str]:
    """(modes, quality) of a window as compact JSON text."""
    modes = [{"f": m.frequency_hz, "fs": _num(m.frequency_std_hz), "z": m.damping_ratio, "zs": _num(m.damping_std),
              "mpc": _num(m.mpc), "shape": [float(v) for v in np.real(m.shape)]} for m in window.modes]
    q = window.quality
    quality = {"channels": [{"sensor": c.sensor, "used": c.used, "reason": c.reason, "residual": _num(c.residual_ratio),
                             "gaps": c.gap_fraction} for c in q.channels],
               "n": q.n_samples, "fs": _num(q.fs_hz), "afs": _num(q.analysis_fs_hz), "gaps": q.gaps,
               "rms": _num(q.excitation_rms), "observable": q.observable, "cond": _num(q.condition_number),
               "notes": list(q.notes)}
    return json.dumps(modes, separators=(",", ":")), json.dumps(quality, separators=(",", ":"))


def window_from_json(start_s: float, end_s: float, modes: str, quality: str, tags: str) -> WindowResult:
    """Inverse of `window_to_json` (stabilisation data is not stored)."""
    ms = tuple(IdentifiedMode(frequency_hz=m["f"], damping_ratio=m["z"], shape=np.array(m["shape"]),
                              frequency_std_hz=_val(m["fs"]), damping_std=_val(m["zs"]), mpc=_val(m["mpc"]))
               for m in json.loads(modes))
    q = json.loads(quality)
    channels = tuple(ChannelQuality(c["sensor"], c["used"], c["reason"], _val(c["residual"]), c["gaps"])
                     for c in q["channels"])
    dq = DataQuality(channels=channels, n_samples=q["n"], fs_hz=_val(q["fs"]), analysis_fs_hz=_val(q["afs"]),
                     gaps=q["gaps"], excitation_rms=_val(q["rms"]), observable=q["observable"],
                     condition_number=_val(q["cond"]), notes=tuple(q["notes"]))
    return WindowResult(start_s, end_s, ms, dq, tags=tuple(json.loads(tags)))


class History:
    """SQLite store of windows and diagnoses for one facility; use as a context manager."""

    def __init__(self, path: str | Path, facility: str) -> None:
        self.path = Path(path)
        self.facility = facility
        try:
            self.db = sqlite3.connect(self.path)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.executescript("""
                CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
                CREATE TABLE IF NOT EXISTS windows (id INTEGER PRIMARY KEY, start_s REAL NOT NULL,
                    end_s REAL NOT NULL, modes TEXT NOT NULL, quality TEXT NOT NULL, tags TEXT NOT NULL);
                CREATE INDEX IF NOT EXISTS windows_end ON windows (end_s);
                CREATE TABLE IF NOT EXISTS diagnoses (id INTEGER PRIMARY KEY, time_s REAL NOT NULL,
                    kind TEXT NOT NULL, level TEXT NOT NULL, message TEXT NOT NULL, json TEXT NOT NULL);
                CREATE INDEX IF NOT EXISTS diagnoses_time ON diagnoses (time_s);
            """)
            meta = dict(self.db.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.Error as exc:
            raise HistoryError(f"{self.path}: cannot use as a history database: {exc}") from None
        if not meta:
            with self.db:
                self.db.executemany("INSERT INTO meta VALUES (?, ?)",
                                    [("schema", SCHEMA_VERSION), ("facility", facility)])
        elif meta.get("facility") != facility:
            self.db.close()
            raise HistoryError(f"{self.path}: history of facility {meta.get('facility')!r}, not {facility!r}; "
                               f"use another file")
        elif meta.get("schema") != SCHEMA_VERSION:
            self.db.close()
            raise HistoryError(f"{self.path}: history schema {meta.get('schema')}, this version reads "
                               f"{SCHEMA_VERSION}")

    def __enter__(self) -> History:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.db.close()

    def add(self, window: WindowResult, diagnosis: Diagnosis | None = None) -> None:
        """Store one window (and the diagnosis made after it), committed at once."""
        modes, quality = window_to_json(window)
        with self.db:
            self.db.execute("INSERT INTO windows (start_s, end_s, modes, quality, tags) VALUES (?, ?, ?, ?, ?)",
                            (window.start_s, window.end_s, modes, quality, json.dumps(list(window.tags))))
            if diagnosis is not None:
                self.db.execute("INSERT INTO diagnoses (time_s, kind, level, message, json) VALUES (?, ?, ?, ?, ?)",
                                (diagnosis.time_s, diagnosis.kind, diagnosis.level.name, diagnosis.message,
                                 json.dumps(diagnosis.to_dict())))

    def __len__(self) -> int:
        return int(self.db.execute("SELECT COUNT(*) FROM windows").fetchone()[0])

    def windows(self, last: int | None = None) -> list[WindowResult]:
        """Stored windows in time order; only the newest `last` ones if given."""
        rows = self.db.execute("SELECT start_s, end_s, modes, quality, tags FROM windows ORDER BY end_s DESC, id DESC"
                               + (" LIMIT ?" if last is not None else ""),
                               (last,) if last is not None else ()).fetchall()
        return [window_from_json(*r) for r in reversed(rows)]

    def diagnoses(self, since_s: float = float("-inf")) -> list[dict]:
        """Stored diagnoses (their `to_dict()`), oldest first."""
        rows = self.db.execute("SELECT json FROM diagnoses WHERE time_s >= ? ORDER BY time_s, id", (since_s,))
        return [json.loads(r[0]) for r in rows.fetchall()]

    def frequency_series(self) -> tuple[np.ndarray, list[list[float]]]:
        """Window end times and each window's identified frequencies, for trend plots."""
        rows = self.db.execute("SELECT end_s, modes FROM windows ORDER BY end_s, id").fetchall()
        return np.array([r[0] for r in rows]), [[m["f"] for m in json.loads(r[1])] for r in rows]


def restore(diagnoser: Diagnoser, history: History) -> int:
    """Replay enough stored windows to rebuild the diagnoser's baseline and charts; returns how many."""
    cfg = diagnoser.config
    need = cfg.baseline.max_windows + cfg.baseline.lag_windows + cfg.max_windows
    windows = history.windows(last=need)
    for w in windows:
        diagnoser.observe(w)
    return len(windows)
