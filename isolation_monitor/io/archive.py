"""Archives of recordings for `analyze`: many bags and folders of bags, in the order of their own header stamps.

A *recording* is a run of bags whose data continue each other: a bag that starts no more than one analysis window
after the previous one ended belongs to it (the closed segments `isolation-monitor record` writes), a longer gap
starts the next recording. `WindowStream` restarts its pipeline at such a gap anyway, so recordings identified
independently give exactly the windows one stream over the whole archive gives: they can be identified anywhere,
in any order (here, in worker processes, on a Dask cluster), while the caller grades their windows in time order.
`in_order` runs a function over recordings on any `concurrent.futures.Executor` and hands the results back in
submission order, with a bounded number in flight (memory stays bounded whatever the archive's size).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing as mp
import os
import signal
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from ..core.errors import ConfigError, IsolationMonitorError
from ..core.model.facility import Facility
from .bagread import BAG_SUFFIXES, BagError, ImuBag

T = TypeVar("T")
R = TypeVar("R")


def _is_bag(p: Path) -> bool:
    return (p.is_file() and p.suffix in BAG_SUFFIXES) or (p.is_dir() and (p / "metadata.yaml").is_file())


def _unclosed(p: Path) -> bool:
    """A rosbag2 directory without its metadata.yaml: the segment a killed `record` left open (or a bag still being
    written). Given by name it is read from its storage file; inside a folder it is left out, as it always was."""
    return p.is_dir() and any(c.suffix in BAG_SUFFIXES and c.name.startswith(f"{p.name}_") for c in p.iterdir())


def find_bags(inputs: Sequence[str | Path]) -> list[Path]:
    """The bags named by `inputs`: a bag (rosbag2 directory, .mcap/.db3 file) is itself; a folder gives the bags in
    it (bag directories and bag files, as a folder of segments always did) and those of its sub-folders,
    recursively (an archive of nights, some a folder of segments), in name order. Duplicates once."""
    found: list[Path] = []
    for item in inputs:
        p = Path(item)
        if not p.exists():
            raise BagError(f"{p}: no such bag (give a rosbag2 directory, a .mcap/.db3 file or a folder of bags)")
        if p.is_file() and p.suffix not in BAG_SUFFIXES:
            raise BagError(f"{p}: not a rosbag2 file (expected .mcap or .db3)")
        got = [p] if _is_bag(p) else _folder_bags(p)
        if not got:
            raise BagError(f"{p}: no metadata.yaml and no .mcap/.db3 files or bag directories inside: not a bag")
        found += got
    seen: set[Path] = set()
    unique = []
    for p in found:
        if (key := p.resolve()) not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def _folder_bags(folder: Path) -> list[Path]:
    found = []
    for c in sorted(folder.iterdir()):
        if _is_bag(c):
            found.append(c)
        elif c.is_dir() and not _unclosed(c):
            found += _folder_bags(c)
    return found


@dataclass(frozen=True)
class BagSpan:
    """One bag's place on the data's clock: first and last header stamps (s), sensor messages, sample rate."""

    path: Path
    first_s: float
    last_s: float
    messages: int
    sample_rate_hz: float


def scan_bag(path: Path, facility: Facility) -> BagSpan:
    """Open a bag and read where its data lie (its first messages and its end); BagError if it cannot be read as a
    recording of the facility."""
    with ImuBag(path, facility) as bag:
        first, last = bag.stamp_span()
        return BagSpan(path, first, last, bag.message_count, bag.sample_rate())


def scan_or_why(path: Path, facility: Facility) -> BagSpan | str:
    """`scan_bag`, with a bag that cannot be read as the one line why (a worker's task: a user's bad bag is a
    result, not a failure in the engine's logs)."""
    try:
        return scan_bag(path, facility)
    except IsolationMonitorError as exc:
        return str(exc)


@dataclass(frozen=True)
class Recording:
    """Bags whose data continue each other, analysed as one stream (ordered by their first header stamps)."""

    bags: tuple[BagSpan, ...]

    @property
    def paths(self) -> tuple[Path, ...]:
        return tuple(b.path for b in self.bags)

    @property
    def name(self) -> str:
        """The first bag's path, and how many more bags continue it."""
        more = len(self.bags) - 1
        return str(self.bags[0].path) + (f" (+{more} continuing bag{'s' if more > 1 else ''})" if more else "")

    @property
    def first_s(self) -> float:
        return self.bags[0].first_s

    @property
    def last_s(self) -> float:
        return max(b.last_s for b in self.bags)

    @property
    def messages(self) -> int:
        return sum(b.messages for b in self.bags)

    @property
    def duration_s(self) -> float:
        """From the first to the last header stamp plus one sample period (what windows can cover)."""
        return self.last_s - self.first_s + 1.0 / self.bags[0].sample_rate_hz


def recordings(spans: Iterable[BagSpan], gap_s: float) -> list[Recording]:
    """Bags in time order (first header stamp, then path), grouped into recordings: a bag starting within `gap_s`
    (the analysis window) of the end of the bags before it continues their recording."""
    ordered = sorted(spans, key=lambda b: (b.first_s, str(b.path)))
    groups: list[list[BagSpan]] = []
    for b in ordered:
        if groups and b.first_s - max(g.last_s for g in groups[-1]) <= gap_s:
            groups[-1].append(b)
        else:
            groups.append([b])
    return [Recording(tuple(g)) for g in groups]


# -- running recordings on an executor -----------------------------------------------------------------------------
def default_jobs() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _worker_init() -> None:
    """In a worker process: Ctrl-C at a terminal reaches the whole process group, but stopping is the client's to
    decide (it cancels what is queued and ends the workers); a client that died (SIGKILL) takes the worker along."""
    from ..core.oma.worker import exit_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent()


# What every worker imports: loaded once in the fork server, so a worker starts in milliseconds, not seconds.
WORKER_MODULES = ("isolation_monitor.offline", "isolation_monitor.split", "isolation_monitor.io.bagread",
                  "isolation_monitor.io.archive",
                  "isolation_monitor.core.oma.stream", "isolation_monitor.core.oma.worker")


def process_pool(jobs: int) -> cf.ProcessPoolExecutor:
    """`jobs` worker processes, forked from a fresh fork server that has loaded `WORKER_MODULES` (never forked from
    this process, which may run threads; spawning each would import numpy, scipy and rosbags again each time)."""
    if jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(WORKER_MODULES))
    return cf.ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init)


def dask_executor(address: str) -> tuple[cf.Executor, int, Callable[[], None]]:
    """A `concurrent.futures.Executor` on the Dask cluster at `address` (`tcp://host:8786`), the cluster's worker
    threads, and how to close the connection. ConfigError when dask.distributed is missing or unreachable."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs dask.distributed: pip install 'isolation_monitor[dask]' (or "
                          "'distributed')") from None
    try:
        client = Client(address, timeout=30)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {address}: cannot connect to the Dask scheduler: {exc}") from None
    return client.get_executor(), max(1, sum(client.nthreads().values())), client.close


def stop(executor: cf.Executor, at_once: bool = True) -> None:
    """Cancel what is queued and, for a local process pool, end the workers at once (Ctrl-C must not wait for an
    hour-long recording to finish); `at_once=False` when all is done: the idle workers exit by themselves."""
    if not at_once:
        executor.shutdown(wait=True)
        return
    procs = list((getattr(executor, "_processes", None) or {}).values())  # shutdown forgets them
    executor.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            proc.terminate()
    for proc in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            proc.join(5)


@dataclass
class Done:
    """A task's outcome, handed back in submission order: its result, or what it raised."""

    index: int
    result: Any = None
    error: BaseException | None = None


def in_order(fn: Callable[[T], R], items: Iterable[T], executor: cf.Executor, *, ahead: int,
             on_done: Callable[[int], None] | None = None) -> Iterator[Done]:
    """`fn(item)` for each item on `executor`, yielded in the items' order as `Done` (an exception inside a task is
    its `error`, the others go on). The first `ahead` tasks are submitted at once, before the first result is asked
    for (the caller may set up meanwhile); at most `ahead` are submitted and not yet yielded, so finished results
    wait in memory only for the earlier ones; `items` is taken from as tasks are submitted (a generator may plan
    the next ones meanwhile). `on_done(index)` is called as each task finishes, in any order (progress). On an
    exception of the caller's (Ctrl-C), or when the iterator is closed or dropped, queued tasks are cancelled."""
    ordered = _in_order(fn, items, executor, ahead, on_done)
    next(ordered)  # submits the first tasks; the generator is started, so closing it cancels them
    return ordered


def _in_order(fn: Callable[[T], R], items: Iterable[T], executor: cf.Executor, ahead: int,
              on_done: Callable[[int], None] | None) -> Iterator[Any]:
    """`in_order`'s generator: yields None once its first tasks are submitted, then the `Done`s."""
    pending: deque[tuple[int, cf.Future[Any]]] = deque()
    reported: set[int] = set()
    source = iter(items)
    nxt = 0

    def fill() -> None:
        nonlocal nxt
        while len(pending) < max(1, ahead):
            try:
                item = next(source)
            except StopIteration:
                return
            pending.append((nxt, executor.submit(fn, item)))
            nxt += 1

    try:
        fill()
        yield None
        while pending:
            waiting = [f for _, f in pending]
            done, _ = cf.wait(waiting, timeout=0.5, return_when=cf.FIRST_COMPLETED)
            if on_done is not None:
                for i, f in pending:
                    if f in done and i not in reported:
                        reported.add(i)
                        on_done(i)
            while pending and pending[0][1].done():
                i, f = pending.popleft()
                fill()  # the next task is queued before this result is handled: no worker waits for the caller
                try:
                    got = Done(i, result=f.result())
                except cf.CancelledError as exc:
                    got = Done(i, error=exc)
                except Exception as exc:  # the task raised, or its worker died: this item only
                    got = Done(i, error=exc)
                yield got
    finally:
        for _, f in pending:
            f.cancel()
