"""Persistent history of identified windows and diagnoses (SQLite, stdlib): a set of windows, so trends survive
restarts and re-analysing data never counts it twice.

One file per facility (by name). Windows belong to a *series*: the facility's content digest and the pipeline
settings' digest (`core.monitor.service.facility_digest`, `core.oma.pipeline.pipeline_id`); the diagnosis resumes
only from windows of its own series, so a changed facility (new values under the same name, a calibration) or a
changed setting (rate, window, overlap, identification settings) starts a new baseline instead of mixing. Within a
series a window is identified by its span on the data's own clock: a window starting less than half a window step
from a stored one is the same data and is not added again (`add` says so), a window older than the newest stored
one is merged in time order. So rerunning `analyze` on a recording, or on one overlapping stored data, adds
nothing, and the diagnosis made from the windows before it is the first run's.

Every window is stored as a document of the window schema (io/schema.py, without shapes at the sensors or
spectra), each diagnosis as its `to_dict()`; `core.monitor.service.restore` replays the stored windows through
`Diagnoser.observe`, which rebuilds the baseline and the EWMA/CUSUM charts exactly as they were, without re-running
any localisation. Writes are committed per window (WAL journal), so a crash loses at most the window being written.
Files of history schema 1 and 2 are converted when opened (their windows form a series of their own, 'legacy':
their settings are unknown; repeated windows are kept once).

For archive work (`coverage`): whether the windows of a series already cover a time span is one indexed query, so
recordings already in the history can be skipped before anything is read but their first and last stamps.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sqlite3
import stat
from pathlib import Path
from urllib.parse import quote

import numpy as np

from ..core.errors import IsolationMonitorError
from ..core.monitor.diagnosis import Diagnosis
from ..core.results import ChannelQuality, DataQuality, IdentifiedMode, WindowResult, window_step
from .schema import window_from_dict, window_to_dict

SCHEMA_VERSION = "3"
LEGACY = ("legacy", "")  # the series of windows converted from history schema 1 or 2
Series = tuple[str, str]  # (facility digest, pipeline id)
_TABLES = (
    "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    "CREATE TABLE IF NOT EXISTS series (id INTEGER PRIMARY KEY, facility_digest TEXT NOT NULL, "
    "pipeline_id TEXT NOT NULL, UNIQUE (facility_digest, pipeline_id))",
    "CREATE TABLE IF NOT EXISTS windows (id INTEGER PRIMARY KEY, series INTEGER NOT NULL, start_s REAL NOT NULL, "
    "end_s REAL NOT NULL, step_s REAL NOT NULL, doc TEXT NOT NULL, digest TEXT)",
    "CREATE INDEX IF NOT EXISTS windows_span ON windows (series, start_s)",
    "CREATE TABLE IF NOT EXISTS diagnoses (id INTEGER PRIMARY KEY, series INTEGER NOT NULL, time_s REAL NOT NULL, "
    "kind TEXT NOT NULL, level TEXT NOT NULL, message TEXT NOT NULL, json TEXT NOT NULL)",
    "CREATE INDEX IF NOT EXISTS diagnoses_time ON diagnoses (series, time_s)",
)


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


def _sig(x: float, digits: int = 6) -> str:
    return "nan" if not np.isfinite(x) else f"{x:.{digits}g}"


def content_digest(window: WindowResult) -> str:
    """A digest of what a window's data gave (its identified modes' frequencies and damping to 6 significant
    digits, its sample count, each channel's use and share of gaps): the same recording analysed again with the
    same settings gives the same digest (its last bits may differ between machines, far within the rounding),
    another recording whose stamps coincide (sensors stamping time since boot, a restarted clock) another."""
    q = window.quality
    parts = [[_sig(m.frequency_hz), _sig(m.damping_ratio)] for m in window.modes]
    channels = [[c.sensor, bool(c.used), _sig(c.gap_fraction)] for c in q.channels]
    text = json.dumps([parts, int(q.n_samples), channels], separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _check_ours(path: Path, facility: str) -> bool:
    """Refuse, before anything is written, a file that is not a history of ours (a rosbag2 .db3, another
    program's database, not SQLite at all, a device, a folder), another facility's history or a newer schema:
    opened read-only, its tables and meta are looked at. Returns whether the file exists (False: a new history
    will be created)."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return False
    except OSError as exc:
        raise HistoryError(f"{path}: cannot use as a history: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        raise HistoryError(f"{path}: not a regular file; a history is an SQLite file")
    if os.path.getsize(path) == 0:
        return True  # an empty file (touched): becomes a history
    ro = None
    try:
        # without a -wal beside it every page is in the file: read it as immutable, so that not even SQLite's
        # -wal/-shm of a read-only connection to a WAL file are left behind
        immutable = "&immutable=1" if not path.with_name(path.name + "-wal").exists() else ""
        ro = sqlite3.connect(f"file:{quote(str(path.resolve()))}?mode=ro{immutable}", uri=True)
        tables = sorted(r[0] for r in ro.execute("SELECT name FROM sqlite_master WHERE type='table'"))
        meta = dict(ro.execute("SELECT key, value FROM meta").fetchall()) if "meta" in tables else {}
    except sqlite3.Error as exc:
        raise HistoryError(f"{path}: cannot use as a history ({exc}); nothing was written to it, use another "
                           f"file") from None
    finally:
        if ro is not None:
            ro.close()
    if "schema" not in meta or "facility" not in meta:
        shown = ", ".join(tables[:6]) + (", ..." if len(tables) > 6 else "") if tables else "none"
        hint = " (a rosbag2 recording?)" if {"messages", "topics"} <= set(tables) else ""
        raise HistoryError(f"{path}: an SQLite file but not a history of isolation_monitor (tables: {shown})"
                           f"{hint}; nothing was written to it, use another file")
    if meta["facility"] != facility:
        raise HistoryError(f"{path}: history of facility {meta['facility']!r}, not {facility!r}; use another file")
    if meta["schema"] not in ("1", "2", SCHEMA_VERSION):
        raise HistoryError(f"{path}: history schema {meta['schema']}, this version reads {SCHEMA_VERSION} (and "
                           f"converts 1 and 2)")
    return True


def _remove_new(path: Path) -> None:
    """Remove what a failed first open created (the file and SQLite's journals)."""
    for p in (path, *(path.with_name(path.name + s) for s in ("-journal", "-wal", "-shm"))):
        with contextlib.suppress(OSError):
            p.unlink()


class History:
    """SQLite store of windows and diagnoses for one facility (a `core.monitor.service.HistoryStore`); use as a
    context manager. One connection, used from the thread that opened it."""

    def __init__(self, path: str | Path, facility: str) -> None:
        self.path = Path(path)
        self.facility = facility
        self._series_ids: dict[Series, int] = {}
        existed = _check_ours(self.path, facility)
        try:
            self._open(facility)
        except BaseException:
            if not existed:
                _remove_new(self.path)
            raise

    def _open(self, facility: str) -> None:
        try:
            self.db = sqlite3.connect(self.path)
            self.db.execute("PRAGMA journal_mode=WAL")
            meta = dict(self.db.execute("SELECT key, value FROM meta").fetchall()) if self._has("meta") else {}
            if meta.get("facility", facility) != facility:
                self.db.close()
                raise HistoryError(f"{self.path}: history of facility {meta.get('facility')!r}, not {facility!r}; "
                                   f"use another file")
            schema = meta.get("schema")
            if meta and schema not in ("1", "2", SCHEMA_VERSION):
                self.db.close()
                raise HistoryError(f"{self.path}: history schema {schema}, this version reads {SCHEMA_VERSION} "
                                   f"(and converts 1 and 2)")
            if schema in ("1", "2"):
                self._convert(schema)
            with self.db:
                for statement in _TABLES:
                    self.db.execute(statement)
                columns = {r[1] for r in self.db.execute("PRAGMA table_info(windows)")}
                if "digest" not in columns:  # schema 3 before content digests: NULL, compared by span only
                    self.db.execute("ALTER TABLE windows ADD COLUMN digest TEXT")
            if not meta:
                with self.db:
                    self.db.executemany("INSERT INTO meta VALUES (?, ?)",
                                        [("schema", SCHEMA_VERSION), ("facility", facility)])
        except sqlite3.Error as exc:
            raise HistoryError(f"{self.path}: cannot use as a history database: {exc}") from None

    def _has(self, table: str) -> bool:
        return self.db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", (table,)).fetchone() \
            is not None

    def _convert(self, schema: str) -> None:
        """Rewrite a schema-1 or -2 file as schema 3 in one transaction (all or nothing): its windows, each span
        once, become the legacy series; its diagnoses are kept with them."""
        try:
            if schema == "1":
                rows = self.db.execute("SELECT id, start_s, end_s, modes, quality, tags FROM windows "
                                       "ORDER BY id").fetchall()
                windows = [_v1_window(s, e, m, q, t) for _, s, e, m, q, t in rows]
            else:
                rows = self.db.execute("SELECT doc FROM windows ORDER BY id").fetchall()
                windows = [window_from_dict(json.loads(d))[0] for (d,) in rows]
        except (ValueError, KeyError, TypeError, IsolationMonitorError) as exc:
            self.db.close()
            raise HistoryError(f"{self.path}: history schema {schema} with an unreadable window ({exc!r}); cannot "
                               f"convert it, use another file") from None
        seen: set[tuple[float, float]] = set()
        kept = []
        for w in windows:
            if (w.start_s, w.end_s) not in seen:  # schema 2 stored a re-analysed recording again
                seen.add((w.start_s, w.end_s))
                kept.append(w)
        diagnoses = self.db.execute("SELECT time_s, kind, level, message, json FROM diagnoses ORDER BY id").fetchall()
        with self.db:
            self.db.execute("DROP TABLE windows")
            self.db.execute("DROP TABLE diagnoses")
            self.db.execute("DROP INDEX IF EXISTS windows_end")
            self.db.execute("DROP INDEX IF EXISTS diagnoses_time")
            for statement in _TABLES:
                self.db.execute(statement)
            series = self._series_id(LEGACY)
            self.db.executemany("INSERT INTO windows (series, start_s, end_s, step_s, doc, digest) VALUES "
                                "(?, ?, ?, ?, ?, ?)",
                                [(series, w.start_s, w.end_s, window_step(w), _doc(w), content_digest(w))
                                 for w in sorted(kept, key=lambda w: w.start_s)])
            self.db.executemany("INSERT INTO diagnoses (series, time_s, kind, level, message, json) VALUES "
                                "(?, ?, ?, ?, ?, ?)", [(series, *d) for d in diagnoses])
            self.db.execute("UPDATE meta SET value = ? WHERE key = 'schema'", (SCHEMA_VERSION,))

    def __enter__(self) -> History:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.db.close()

    # -- series ------------------------------------------------------------------------------------------------
    def _series_id(self, series: Series, create: bool = True) -> int | None:
        if series in self._series_ids:
            return self._series_ids[series]
        row = self.db.execute("SELECT id FROM series WHERE facility_digest = ? AND pipeline_id = ?",
                              series).fetchone()
        if row is None:
            if not create:
                return None
            row = (self.db.execute("INSERT INTO series (facility_digest, pipeline_id) VALUES (?, ?)",
                                   series).lastrowid,)
        self._series_ids[series] = int(row[0])
        return int(row[0])

    def series(self) -> list[tuple[Series, int]]:
        """Every series with its number of windows, oldest series first."""
        rows = self.db.execute("SELECT s.facility_digest, s.pipeline_id, COUNT(w.id) FROM series s LEFT JOIN "
                               "windows w ON w.series = s.id GROUP BY s.id ORDER BY s.id").fetchall()
        return [((f, p), int(n)) for f, p, n in rows]

    def latest_series(self, facility_digest: str) -> Series | None:
        """The series of this facility digest that received a window last (None: none has windows)."""
        row = self.db.execute("SELECT s.pipeline_id FROM windows w JOIN series s ON s.id = w.series WHERE "
                              "s.facility_digest = ? ORDER BY w.id DESC LIMIT 1", (facility_digest,)).fetchone()
        return None if row is None else (facility_digest, str(row[0]))

    # -- windows -----------------------------------------------------------------------------------------------
    def add(self, window: WindowResult, diagnosis: Diagnosis | None = None, series: Series = ("", "")) -> str | None:
        """Store one window of `series` (and the diagnosis made after it), committed at once. Returns None when
        stored, else one line saying why not (the same data is already in the history). A window older than the
        newest stored one is merged in time order. HistoryError when the span is stored with other content (its
        digest, `content_digest`): other data whose stamps coincide is never taken for data already stored."""
        step = window_step(window)
        digest = content_digest(window)
        try:
            with self.db:
                sid = self._series_id(series)
                same = self._stored_at(sid, window)
                if same is not None and same[2] is not None and same[2] != digest:
                    raise HistoryError(
                        f"{self.path}: window {window.start_s:.3f}-{window.end_s:.3f} s not stored: the history "
                        f"holds {same[0]:.3f}-{same[1]:.3f} s (same facility and settings) with other content "
                        f"(other identified modes): another recording whose stamps coincide (a clock that "
                        f"restarted, time since boot?); use another --history file for it")
                if same is not None:
                    return (f"window {window.start_s:.3f}-{window.end_s:.3f} s is already in the history (as "
                            f"{same[0]:.3f}-{same[1]:.3f} s, same facility and settings): not added again")
                self.db.execute("INSERT INTO windows (series, start_s, end_s, step_s, doc, digest) VALUES "
                                "(?, ?, ?, ?, ?, ?)", (sid, window.start_s, window.end_s, step, _doc(window), digest))
                if diagnosis is not None:
                    self.db.execute("INSERT INTO diagnoses (series, time_s, kind, level, message, json) VALUES "
                                    "(?, ?, ?, ?, ?, ?)", (sid, diagnosis.time_s, diagnosis.kind,
                                                           diagnosis.level.name, diagnosis.message,
                                                           json.dumps(diagnosis.to_dict())))
        except sqlite3.Error as exc:
            raise HistoryError(f"{self.path}: cannot store the window: {exc}") from None
        return None

    def _stored_at(self, sid: int | None, window: WindowResult) -> tuple[float, float, str | None] | None:
        """The stored window of series `sid` starting within half a step of `window`'s start (start, end, digest)."""
        step = window_step(window)
        row = self.db.execute("SELECT start_s, end_s, digest FROM windows WHERE series = ? AND start_s > ? AND "
                              "start_s < ? LIMIT 1", (sid, window.start_s - 0.5 * step,
                                                      window.start_s + 0.5 * step)).fetchone()
        return None if row is None else (float(row[0]), float(row[1]), row[2])

    def holds(self, window: WindowResult, series: Series) -> bool | None:
        """Whether `window`'s span is stored in `series` with its content (`content_digest`): True the same, False
        other content (another recording whose stamps coincide), None not stored or stored without a digest."""
        sid = self._series_id(series, create=False)
        same = None if sid is None else self._stored_at(sid, window)
        if same is None or same[2] is None:
            return None
        return same[2] == content_digest(window)

    def __len__(self) -> int:
        return int(self.db.execute("SELECT COUNT(*) FROM windows").fetchone()[0])

    def count(self, series: Series, before_s: float | None = None) -> int:
        """Windows stored in `series` (starting before `before_s` if given)."""
        sid = self._series_id(series, create=False)
        if sid is None:
            return 0
        before = np.inf if before_s is None else before_s
        return int(self.db.execute("SELECT COUNT(*) FROM windows WHERE series = ? AND start_s < ?",
                                   (sid, before)).fetchone()[0])

    def documents(self, last: int | None = None, *, series: Series | None = None, before_s: float | None = None,
                  after_s: float | None = None) -> list[dict]:
        """Stored window documents in time order (of `series`, starting before `before_s`, ending after `after_s`,
        each if given); only the newest `last` ones if given."""
        where, args = [], []
        if after_s is not None:
            where.append("end_s > ?")
            args.append(after_s)
        if series is not None:
            sid = self._series_id(series, create=False)
            if sid is None:
                return []
            where.append("series = ?")
            args.append(sid)
        if before_s is not None:
            where.append("start_s < ?")
            args.append(before_s)
        query = "SELECT doc FROM windows" + (" WHERE " + " AND ".join(where) if where else "")
        query += " ORDER BY start_s DESC, id DESC" + (" LIMIT ?" if last is not None else "")
        rows = self.db.execute(query, (*args, *([last] if last is not None else []))).fetchall()
        return [json.loads(r[0]) for r in reversed(rows)]

    def windows(self, last: int | None = None, after_s: float | None = None, *, series: Series | None = None,
                before_s: float | None = None) -> list[WindowResult]:
        """Stored windows in time order (see `documents`; only those ending after `after_s` if given)."""
        return [window_from_dict(d)[0] for d in self.documents(last, series=series, before_s=before_s,
                                                                after_s=after_s)]

    def coverage(self, series: Series, start_s: float, end_s: float) -> float:
        """Share of [start_s, end_s] (data clock, s) covered by stored windows of `series`: 1.0 means a recording of
        that span is already in the history (archive analysis skips it). One indexed query."""
        sid = self._series_id(series, create=False)
        if sid is None or not end_s > start_s:
            return 0.0
        longest = self.db.execute("SELECT MAX(end_s - start_s) FROM windows WHERE series = ?", (sid,)).fetchone()[0]
        rows = self.db.execute("SELECT start_s, end_s FROM windows WHERE series = ? AND start_s < ? AND start_s >= ? "
                               "ORDER BY start_s", (sid, end_s, start_s - float(longest or 0.0))).fetchall()
        covered, reach = 0.0, start_s
        for a, b in rows:
            a, b = max(a, reach), min(b, end_s)
            if b > a:
                covered += b - a
                reach = b
        return covered / (end_s - start_s)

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

    def add(self, window: WindowResult, diagnosis: Diagnosis | None = None, series: Series = ("", "")) -> str | None:
        with History(self.path, self.facility) as h:
            return h.add(window, diagnosis, series)

    def holds(self, window: WindowResult, series: Series) -> bool | None:
        with History(self.path, self.facility) as h:
            return h.holds(window, series)

    def windows(self, last: int | None = None, after_s: float | None = None, *, series: Series | None = None,
                before_s: float | None = None) -> list[WindowResult]:
        with History(self.path, self.facility) as h:
            return h.windows(last, after_s, series=series, before_s=before_s)

    def latest_series(self, facility_digest: str) -> Series | None:
        with History(self.path, self.facility) as h:
            return h.latest_series(facility_digest)

    def count(self, series: Series, before_s: float | None = None) -> int:
        with History(self.path, self.facility) as h:
            return h.count(series, before_s)

    def coverage(self, series: Series, start_s: float, end_s: float) -> float:
        with History(self.path, self.facility) as h:
            return h.coverage(series, start_s, end_s)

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
