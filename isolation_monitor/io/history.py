"""Persistent history of identified windows and diagnoses (SQLite, stdlib), so trends survive restarts.

One file per facility. Every window is stored as a document of the window schema (io/schema.py, without shapes at
the sensors or spectra), each diagnosis as its `to_dict()`; `core.monitor.service.restore` replays the stored
windows through `Diagnoser.observe`, which rebuilds the baseline and the EWMA/CUSUM charts exactly as they were,
without re-running any localisation. Writes are committed per window (WAL journal), so a crash loses at most the
window being written. A file of history schema 1 (compact window rows) is converted to schema 2 when opened.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np

from ..core.errors import IsolationMonitorError
from ..core.monitor.diagnosis import Diagnosis
from ..core.results import ChannelQuality, DataQuality, IdentifiedMode, WindowResult
from .schema import window_from_dict, window_to_dict

SCHEMA_VERSION = "2"
_WINDOWS = ("CREATE TABLE IF NOT EXISTS windows (id INTEGER PRIMARY KEY, start_s REAL NOT NULL, end_s REAL NOT NULL, "
            "doc TEXT NOT NULL)", "CREATE INDEX IF NOT EXISTS windows_end ON windows (end_s)")
_OTHERS = ("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
           "CREATE TABLE IF NOT EXISTS diagnoses (id INTEGER PRIMARY KEY, time_s REAL NOT NULL, kind TEXT NOT NULL, "
           "level TEXT NOT NULL, message TEXT NOT NULL, json TEXT NOT NULL)",
           "CREATE INDEX IF NOT EXISTS diagnoses_time ON diagnoses (time_s)")


class HistoryError(IsolationMonitorError):
    """The history file cannot be used (unreadable, another facility's, or a newer schema)."""


def _v1_window(start_s: float, end_s: float, modes: str, quality: str, tags: str) -> WindowResult:
    """A window row of history schema 1 (compact keys), read once to convert the file."""
    def val(x: float | None) -> float:
        return float("nan") if x is None else float(x)

    ms = tuple(IdentifiedMode(frequency_hz=m["f"], damping_ratio=m["z"], shape=np.array(m["shape"]),
                              frequency_std_hz=val(m["fs"]), damping_std=val(m["zs"]), mpc=val(m["mpc"]))
               for m in json.loads(modes))
    q = json.loads(quality)
    channels = tuple(ChannelQuality(c["sensor"], c["used"], c["reason"], val(c["residual"]), c["gaps"])
                     for c in q["channels"])
    dq = DataQuality(channels=channels, n_samples=q["n"], fs_hz=val(q["fs"]), analysis_fs_hz=val(q["afs"]),
                     gaps=q["gaps"], excitation_rms=val(q["rms"]), observable=q["observable"],
                     condition_number=val(q["cond"]), notes=tuple(q["notes"]))
    return WindowResult(start_s, end_s, ms, dq, tags=tuple(json.loads(tags)))


def _doc(window: WindowResult) -> str:
    return json.dumps(window_to_dict(window), separators=(",", ":"))


class History:
    """SQLite store of windows and diagnoses for one facility (a `core.monitor.service.HistoryStore`); use as a
    context manager. One connection, used from the thread that opened it."""

    def __init__(self, path: str | Path, facility: str) -> None:
        self.path = Path(path)
        self.facility = facility
        try:
            self.db = sqlite3.connect(self.path)
            self.db.execute("PRAGMA journal_mode=WAL")
            meta = dict(self.db.execute("SELECT key, value FROM meta").fetchall()) if self._has("meta") else {}
            if meta.get("facility", facility) != facility:
                self.db.close()
                raise HistoryError(f"{self.path}: history of facility {meta.get('facility')!r}, not {facility!r}; "
                                   f"use another file")
            if meta.get("schema") == "1":
                self._convert_v1()
            elif meta and meta.get("schema") != SCHEMA_VERSION:
                self.db.close()
                raise HistoryError(f"{self.path}: history schema {meta.get('schema')}, this version reads "
                                   f"{SCHEMA_VERSION} (and converts 1)")
            with self.db:
                for statement in (*_OTHERS, *_WINDOWS):
                    self.db.execute(statement)
            if not meta:
                with self.db:
                    self.db.executemany("INSERT INTO meta VALUES (?, ?)",
                                        [("schema", SCHEMA_VERSION), ("facility", facility)])
        except sqlite3.Error as exc:
            raise HistoryError(f"{self.path}: cannot use as a history database: {exc}") from None

    def _has(self, table: str) -> bool:
        return self.db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", (table,)).fetchone() \
            is not None

    def _convert_v1(self) -> None:
        """Rewrite a schema-1 file's windows as schema-2 documents, in one transaction (all or nothing)."""
        rows = self.db.execute("SELECT id, start_s, end_s, modes, quality, tags FROM windows ORDER BY id").fetchall()
        try:
            docs = [(i, s, e, _doc(_v1_window(s, e, m, q, t))) for i, s, e, m, q, t in rows]
        except (ValueError, KeyError, TypeError) as exc:
            self.db.close()
            raise HistoryError(f"{self.path}: history schema 1 with an unreadable window ({exc!r}); cannot "
                               f"convert it, use another file") from None
        with self.db:
            self.db.execute("ALTER TABLE windows RENAME TO windows_v1")
            self.db.execute("DROP INDEX IF EXISTS windows_end")
            for statement in _WINDOWS:
                self.db.execute(statement)
            self.db.executemany("INSERT INTO windows (id, start_s, end_s, doc) VALUES (?, ?, ?, ?)", docs)
            self.db.execute("DROP TABLE windows_v1")
            self.db.execute("UPDATE meta SET value = ? WHERE key = 'schema'", (SCHEMA_VERSION,))

    def __enter__(self) -> History:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.db.close()

    def add(self, window: WindowResult, diagnosis: Diagnosis | None = None) -> None:
        """Store one window (and the diagnosis made after it), committed at once."""
        try:
            with self.db:
                self.db.execute("INSERT INTO windows (start_s, end_s, doc) VALUES (?, ?, ?)",
                                (window.start_s, window.end_s, _doc(window)))
                if diagnosis is not None:
                    self.db.execute("INSERT INTO diagnoses (time_s, kind, level, message, json) VALUES "
                                    "(?, ?, ?, ?, ?)", (diagnosis.time_s, diagnosis.kind, diagnosis.level.name,
                                                        diagnosis.message, json.dumps(diagnosis.to_dict())))
        except sqlite3.Error as exc:
            raise HistoryError(f"{self.path}: cannot store the window: {exc}") from None

    def __len__(self) -> int:
        return int(self.db.execute("SELECT COUNT(*) FROM windows").fetchone()[0])

    def documents(self, last: int | None = None) -> list[dict]:
        """Stored window documents in time order; only the newest `last` ones if given."""
        rows = self.db.execute("SELECT doc FROM windows ORDER BY end_s DESC, id DESC"
                               + (" LIMIT ?" if last is not None else ""),
                               (last,) if last is not None else ()).fetchall()
        return [json.loads(r[0]) for r in reversed(rows)]

    def windows(self, last: int | None = None, after_s: float | None = None) -> list[WindowResult]:
        """Stored windows in time order; only those ending after `after_s` and of them the newest `last`, if given."""
        if after_s is None:
            return [window_from_dict(d)[0] for d in self.documents(last)]
        rows = self.db.execute("SELECT doc FROM windows WHERE end_s > ? ORDER BY end_s DESC, id DESC"
                               + (" LIMIT ?" if last is not None else ""),
                               (after_s,) if last is None else (after_s, last)).fetchall()
        return [window_from_dict(json.loads(r[0]))[0] for r in reversed(rows)]

    @property
    def baseline_after_s(self) -> float | None:
        """Data time of the last re-baseline (`MonitorService.rebaseline`): the baseline is learnt from the windows
        ending after it. None: never re-baselined."""
        row = self.db.execute("SELECT value FROM meta WHERE key = 'baseline_after_s'").fetchone()
        return None if row is None else float(row[0])

    def set_baseline_after(self, time_s: float) -> None:
        """Record a re-baseline at data time `time_s` (committed at once)."""
        try:
            with self.db:
                self.db.execute("INSERT OR REPLACE INTO meta VALUES ('baseline_after_s', ?)", (repr(float(time_s)),))
        except sqlite3.Error as exc:
            raise HistoryError(f"{self.path}: cannot record the re-baseline: {exc}") from None

    def diagnoses(self, since_s: float = float("-inf")) -> list[dict]:
        """Stored diagnoses (their `to_dict()`, the schema's `diagnosis` object), oldest first."""
        rows = self.db.execute("SELECT json FROM diagnoses WHERE time_s >= ? ORDER BY time_s, id", (since_s,))
        return [json.loads(r[0]) for r in rows.fetchall()]


class HistoryFile:
    """A history file opened per use (a `HistoryStore` for a node whose callbacks run in several threads: an
    SQLite connection belongs to its thread). Checked once when created."""

    def __init__(self, path: str | Path, facility: str) -> None:
        self.path, self.facility = Path(path), facility
        History(self.path, facility).close()

    def add(self, window: WindowResult, diagnosis: Diagnosis | None = None) -> None:
        with History(self.path, self.facility) as h:
            h.add(window, diagnosis)

    def windows(self, last: int | None = None, after_s: float | None = None) -> list[WindowResult]:
        with History(self.path, self.facility) as h:
            return h.windows(last, after_s)

    @property
    def baseline_after_s(self) -> float | None:
        with History(self.path, self.facility) as h:
            return h.baseline_after_s

    def set_baseline_after(self, time_s: float) -> None:
        with History(self.path, self.facility) as h:
            h.set_baseline_after(time_s)

    def __len__(self) -> int:
        with History(self.path, self.facility) as h:
            return len(h)
