"""One driver of the core `ModalPipeline` off the caller's thread, shared by `analyze` and the modal_identifier node.

Rows go in, finished windows come out, in FIFO order, so the windows are exactly those `pipeline.push` gives on
the same rows (and chunking never changes them). The pipeline runs in a thread (it overlaps the GIL-bound bag
reading with its LAPACK work) or in a spawned child process (its own CPU and GIL, for the live node). No rclpy
here: the child process imports only the numerical core.

A child exits as soon as its parent is gone (even after SIGKILL, which leaves the parent no time to tell it), so
no worker or multiprocessing resource tracker outlives the node. With `restart=True` (the live node) a worker that
died (killed, out of memory) is started again on the rows it had not yet turned into windows, which the driver
keeps (at most one window's worth): the windows come out as if nothing had happened, and what could not be
recovered is counted in `lost_rows`.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import pickle
import queue
import signal
import threading
from collections.abc import Iterator
from multiprocessing.connection import wait as wait_for
from typing import Any

import numpy as np
import scipy.linalg  # noqa: F401 - loads scipy's OpenBLAS, so that single_threaded_blas finds it

from ..errors import IsolationMonitorError
from ..model.rigid_body import RigidBodyModel
from ..results import WindowResult
from ..settings import RunSettings
from .pipeline import ModalPipeline, PipelineConfig

KINDS = ("process", "thread")
_RESET = "reset"
_BLAS_THREAD_SYMBOLS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                        ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                        ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
                        ("openblas_get_num_threads", "openblas_set_num_threads"))


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run OpenBLAS (numpy's and scipy's copies) on one thread meanwhile, then restore.

    The identification's matrices are small: on a 2-core machine OpenBLAS threads mostly spin, and they halved
    the analysis' speed (measured: 9.6 s -> 4.6 s wall, 6.3 s -> 3.0 s CPU for 20 min at 200 Hz). The cores are
    better spent reading the bag and identifying in parallel. A no-op where OpenBLAS is not found.
    """
    restore = []
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and "/" in line})
    except OSError:
        paths = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, set_ in _BLAS_THREAD_SYMBOLS:
            if hasattr(lib, get) and hasattr(lib, set_):
                restore.append((getattr(lib, set_), int(getattr(lib, get)())))
                getattr(lib, set_)(1)
                break
    try:
        yield
    finally:
        for set_, n in restore:
            set_(n)


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
_GLIBC_THRESHOLD = 128 * 1024  # glibc's default for both


def _env_bytes(name: str) -> int | None:
    """A malloc threshold the environment sets (bytes), None when unset or not a number (glibc ignores it then)."""
    try:
        return int(os.environ[name])
    except (KeyError, ValueError):
        return None


@contextlib.contextmanager
def reused_heap() -> Iterator[None]:
    """Let glibc malloc keep freed memory for reuse meanwhile, where the environment told it to trim eagerly.

    Dask's workers start with MALLOC_TRIM_THRESHOLD_=65536, which also fixes glibc's mmap threshold at 128 KiB: each
    array above it (a chunk of a bag, a window's matrices) is mapped anew and its pages faulted in, and a part of a
    recording cost 1.8 x the CPU it costs elsewhere (bench_stream). For the task, freed memory is kept (thresholds
    256 / 512 MiB); after it the environment's thresholds are restored and the heap trimmed, as the cluster wants.
    A no-op without those variables or without glibc."""
    trim, mmap = _env_bytes("MALLOC_TRIM_THRESHOLD_"), _env_bytes("MALLOC_MMAP_THRESHOLD_")
    libc = None
    if trim is not None or mmap is not None:
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL("libc.so.6")
            libc.mallopt, libc.malloc_trim  # noqa: B018 - glibc only
    if libc is None:
        yield
        return
    libc.mallopt(_M_MMAP_THRESHOLD, 256 << 20)
    libc.mallopt(_M_TRIM_THRESHOLD, 512 << 20)
    try:
        yield
    finally:
        libc.mallopt(_M_MMAP_THRESHOLD, _GLIBC_THRESHOLD if mmap is None else mmap)
        libc.mallopt(_M_TRIM_THRESHOLD, _GLIBC_THRESHOLD if trim is None else trim)
        libc.malloc_trim(0)


def _run(model: RigidBodyModel, fs: float, config: PipelineConfig, inbox: Any, outbox: Any, spawned: bool) -> None:
    """Worker body: push rows until None arrives. A user-data error is reported and the next rows are still
    identified; anything else ends the worker (reported as 'fatal'). Every input item is acknowledged ('done').
    OpenBLAS runs on one thread meanwhile, whichever driver runs the worker: faster on few cores, and its threads
    sum in another order, which changes the identified values in their last digits."""
    if spawned:
        exit_with_parent()
        # Ctrl-C at a terminal reaches the whole process group; stopping is the parent's to decide (it closes us).
        # SIGINT was blocked while we were forked (see PipelineWorker._start), so none is lost in a traceback.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    pipeline = ModalPipeline(model, fs, config)
    try:
        with single_threaded_blas():
            _serve(model, fs, config, inbox, outbox, pipeline)
    except BaseException as exc:  # a bug: hand it to the caller, which raises or reports it
        if spawned:
            try:
                pickle.dumps(exc)
            except Exception:
                exc = RuntimeError(repr(exc))
        outbox.put(("fatal", exc))
    outbox.put(("end", None))


def exit_with_parent() -> None:
    """In a spawned worker: end this process the moment the parent's end of its pipe closes (the parent died)."""
    parent = mp.parent_process()
    if parent is None or parent.sentinel is None:
        return

    def watch(sentinel: int) -> None:
        wait_for([sentinel])
        os._exit(0)  # the main thread may be inside LAPACK: no clean-up to wait for, the parent is gone

    threading.Thread(target=watch, args=(parent.sentinel,), name="isolation_monitor-parent-watch",
                     daemon=True).start()


def _serve(model: RigidBodyModel, fs: float, config: PipelineConfig, inbox: Any, outbox: Any,
           pipeline: ModalPipeline) -> None:
    while (item := inbox.get()) is not None:
        if item == _RESET:
            pipeline = ModalPipeline(model, fs, config)
            outbox.put(("done", 0))
            continue
        t, data = item
        try:
            for window in pipeline.push(t, data):
                outbox.put(("window", window))
        except IsolationMonitorError as exc:
            outbox.put(("error", exc))
        outbox.put(("done", len(t)))


class PipelineWorker:
    """A `ModalPipeline` in a thread or a spawned child process (`kind`), fed through a FIFO.

    `max_pending` bounds the chunks waiting to be identified (`submit` waits while it is reached; 0: unbounded,
    the caller keeps its own account in `pending_rows`). `restart`: start a worker that died again (see module).
    """

    def __init__(self, model: RigidBodyModel, fs: float, config: PipelineConfig, kind: str = "thread",
                 max_pending: int = 0, restart: bool = False) -> None:
        if kind not in KINDS:
            raise IsolationMonitorError(f"worker must be one of {', '.join(KINDS)}, got {kind!r}")
        self._args = (model, fs, config)
        self.fs = float(fs)
        self.kind = kind
        self.max_pending = max_pending
        self.restart = restart
        self._hop_s = RunSettings(config.window_s, config.overlap, fs).step_s  # a window's start to the next's
        self._retained: list[tuple[np.ndarray, np.ndarray]] = []  # rows since the next window's start
        self._progress = True  # a window came out since the worker (re)started
        self._carried: list[tuple[str, Any]] = []  # results taken from a dead worker, not yet handed on
        self._notes: list[str] = []  # restarts not yet reported by `poll`
        self.restarts = 0
        self.lost_rows = 0  # rows a dead worker took with it (0 unless it died twice on the same rows)
        self.pending_rows = 0  # rows handed over and not yet identified
        self._closed = False
        self._start(kind)

    def _start(self, kind: str) -> None:
        model, fs, config = self._args
        spawned = kind == "process"
        self._inbox: Any
        self._outbox: Any  # a multiprocessing or a thread queue: the same interface
        if spawned:
            ctx = mp.get_context("spawn")  # never fork a process that runs DDS threads
            self._inbox, self._outbox = ctx.Queue(self.max_pending), ctx.Queue()
            self._runner: Any = ctx.Process(target=_run, args=(model, fs, config, self._inbox, self._outbox, True),
                                            name="isolation_monitor-identify", daemon=True)
        else:
            self._inbox, self._outbox = queue.Queue(self.max_pending), queue.Queue()
            self._runner = threading.Thread(target=_run, args=(model, fs, config, self._inbox, self._outbox, False),
                                            name="isolation_monitor-identify", daemon=True)
        self.kind = kind
        if spawned:  # the child starts with SIGINT blocked until `_run` ignores it: no traceback while it imports
            mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            try:
                self._runner.start()
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        else:
            self._runner.start()
        self._ended = False

    @property
    def alive(self) -> bool:
        return bool(self._runner.is_alive())

    @property
    def exitcode(self) -> int | None:
        return getattr(self._runner, "exitcode", None)

    def submit(self, t: np.ndarray, data: np.ndarray) -> None:
        """Queue rows (samples, channels) with their times (samples,); nothing to do for no rows."""
        if len(t):
            self.pending_rows += len(t)
            if self.restart:
                self._retained.append((t, data))
            self._put((t, data))

    def reset(self) -> None:
        """Identify the rows queued after this with a fresh pipeline (across a gap in a recording)."""
        self._retained.clear()  # the old pipeline's partial window is dropped by the reset anyway
        self._put(_RESET)

    def _put(self, item: Any) -> None:
        while True:
            if not self.alive:
                if self.restart and not self._closed:
                    self.revive()  # rows are among the retained ones it re-feeds; a reset it is already
                    if item is None:
                        self._inbox.put(None)
                return
            try:
                self._inbox.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def revive(self) -> str | None:
        """If the worker died, start a new one on the retained rows and say so in one line (also among the next
        `poll`'s messages); else None.

        The new worker is of the same kind; if the last one died before finishing a single window, a thread, and
        the rows it died on are dropped (counted in `lost_rows`) rather than fed to it again.
        """
        if self.alive or self._closed:
            return None
        self._carried += list(self._take(block=False))  # results it finished before dying are not lost
        code = self.exitcode
        self._discard_queues()
        rows = sum(len(t) for t, _ in self._retained)
        again = self._progress
        if not again:
            self.lost_rows += rows
            self._retained.clear()
        self._start(self.kind if again else "thread")
        self.restarts += 1
        self._progress = False
        self.pending_rows = 0
        for t, data in self._retained:
            self.pending_rows += len(t)
            self._inbox.put((t, data))
        what = (f"{rows} rows ({rows / self.fs:.1f} s) not yet in a window identified again, none lost" if again
                else f"{rows} rows ({rows / self.fs:.1f} s) it died on dropped")
        self._notes.append(f"identification worker stopped (exit code {code}); restarted ({self.kind}, restart "
                           f"{self.restarts}): {what}")
        return self._notes[-1]

    def _discard_queues(self) -> None:
        if isinstance(self._runner, mp.process.BaseProcess):
            for q in (self._inbox, self._outbox):
                q.cancel_join_thread()  # its reader is dead: a full pipe must not block us forever
                q.close()

    def _take(self, block: bool) -> Iterator[tuple[str, Any]]:
        """('window', WindowResult) / ('error', exc) / ('fatal', exc) as they arrive; with `block`, until the end."""
        while self._carried:
            yield self._carried.pop(0)
        while not self._ended:
            try:
                kind, value = self._outbox.get(timeout=0.5) if block else self._outbox.get_nowait()
            except (queue.Empty, EOFError, OSError, pickle.UnpicklingError):  # (a dead child's half message)
                if block and self.alive:
                    continue
                return
            if kind == "done":
                self.pending_rows -= value
            elif kind == "end":
                self._ended = True
            else:
                if kind == "window":
                    self._forget_before(value.start_s + self._hop_s)
                yield kind, value

    def _forget_before(self, t_next: float) -> None:
        """Drop retained rows before the next window's start: the windows holding them are done."""
        self._progress = True
        cut = t_next - 0.5 / self.fs
        while self._retained and self._retained[0][0][-1] < cut:
            self._retained.pop(0)
        if self._retained:
            t, data = self._retained[0]
            k = int(np.searchsorted(t, cut))
            if k:
                self._retained[0] = (t[k:], data[k:])

    def poll(self) -> tuple[list[WindowResult], list[str]]:
        """Windows finished so far and the errors met meanwhile, as one-line messages (does not wait); a worker
        restarted meanwhile (`restart`) is one of the messages."""
        windows, errors = [], []
        for kind, value in self._take(block=False):
            if kind == "window":
                windows.append(value)
            else:
                errors.append(str(value) if kind == "error" else f"identification failed: {value!r}")
        if self.restart:
            self.revive()
        errors += self._notes
        self._notes.clear()
        return windows, errors

    def ready(self) -> list[WindowResult]:
        """Windows finished so far (does not wait); raises the first error met."""
        return [value for kind, value in self._raising(block=False)]

    def finish(self) -> Iterator[WindowResult]:
        """End the input, then each remaining window as soon as it is done; raises the first error met."""
        self._put(None)
        for _, value in self._raising(block=True):
            yield value

    def _raising(self, block: bool) -> Iterator[tuple[str, Any]]:
        for kind, value in self._take(block):
            if kind != "window":
                raise value
            yield kind, value

    def abandon(self, timeout_s: float = 30.0) -> None:
        """Stop after the current push (Ctrl-C): queued rows are dropped and the worker joined, so the process
        never exits while the worker is inside native FFT/LAPACK code (that aborted the interpreter at shutdown)."""
        with contextlib.suppress(queue.Empty):
            while True:
                self._inbox.get_nowait()
        self.close(timeout_s)

    def close(self, timeout_s: float = 10.0) -> None:
        """End the input and join the worker (a child that does not stop in time is terminated)."""
        self._closed = True
        with contextlib.suppress(queue.Full, ValueError, OSError):
            self._inbox.put(None, timeout=1.0)
        self._runner.join(timeout_s)
        if isinstance(self._runner, mp.process.BaseProcess):
            if self._runner.is_alive():
                self._runner.terminate()
                self._runner.join(2.0)
            for q in (self._inbox, self._outbox):
                q.close()
                q.join_thread()
