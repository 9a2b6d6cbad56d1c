"""Output files of the commands, checked before any work and written whole or not at all.

Checked first (`check_outputs`, before a recording is opened, so a bad path fails at once and not after an hour
of analysis): every output may be written (its folder exists or can be made and is writable; an existing file is
writable), is a new path or a regular file (a device, a folder or a FIFO is refused by name), and is distinct from
the other outputs and from the inputs (`--json X --out X` would leave one of them). A symlink is followed: its
target is what is written, the link stays.

Written (`write_text`): to a temporary file beside the target, then renamed onto it, so a reader never sees half a
file and a failed write (disk full) leaves the old file as it was; the error names the file.
"""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

from ..core.errors import ConfigError, DataError

_KINDS = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISDIR, "a folder"),
          (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"))


def target(path: str | Path) -> Path:
    """What writing `path` changes: the file a symlink (chain) points to, else the path itself, absolute."""
    return Path(os.path.realpath(path))


def check_file(option: str, path: str | Path, *, folder: bool = False) -> Path:
    """One output: `option PATH: ...` (ConfigError) unless it can be written as a regular file (`folder`: as a
    folder of outputs). Creates a missing parent folder. Returns the resolved target."""
    real = target(path)
    try:
        mode = real.stat().st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot be used: {exc.strerror or exc}") from None
    if mode is not None:
        if folder and not stat.S_ISDIR(mode):
            raise ConfigError(f"{option} {path}: exists and is not a folder")
        if not folder and not stat.S_ISREG(mode):
            kind = next((what for test, what in _KINDS if test(mode)), "not a regular file")
            raise ConfigError(f"{option} {path}: is {kind}, not a file; give a file path"
                              + (" or '-' for stdout" if option == "--json" else ""))
        if not os.access(real, os.W_OK):
            raise ConfigError(f"{option} {path}: not writable")
    parent = real if folder else real.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option}: cannot create folder {parent}: {exc.strerror or exc}") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{option}: folder {parent} is not writable")
    return real


def check_outputs(outputs: Iterable[tuple[str, str | Path | None]], inputs: Sequence[str | Path] = (),
                  folders: Sequence[str] = ("--report",)) -> None:
    """Every given output (option, path; None or '-' skipped; the options in `folders` are folders) checked by
    `check_file`, and no two the same file, nor an output one of the `inputs`."""
    seen: dict[Path, str] = {}
    for option, path in outputs:
        if path is None or str(path) == "-":
            continue
        if str(path) == "":
            raise ConfigError(f"{option}: empty path")
        real = check_file(option, path, folder=option in folders)
        if real in seen:
            raise ConfigError(f"{option} {path}: the same file as {seen[real]}; give each output its own path")
        seen[real] = f"{option} {path}"
    for src in inputs:
        real = target(src)
        for out, what in seen.items():
            if out == real:
                raise ConfigError(f"{what}: would overwrite the input {src}; write the outputs elsewhere")


def check_inputs(paths: Sequence[str | Path], what: str = "BAG") -> None:
    """Input paths as given on the command line: an empty one (an unset shell variable: `analyze "$BAG"`) is refused
    rather than read as the current folder, and one given twice (also by another spelling or a symlink) rather than
    counted twice."""
    seen: dict[Path, str] = {}
    for p in paths:
        if not str(p).strip():
            raise ConfigError(f"{what}: an empty path (an unset variable?); give the recording's path")
        real = target(p)
        if real in seen:
            same = "" if seen[real] == str(p) else f" (as {seen[real]})"
            raise ConfigError(f"{what} {p}: given twice{same}; each recording counts once")
        seen[real] = str(p)


def write_text(path: str | Path, text: str, option: str = "") -> None:
    """Write `text` to `path` whole: a temporary file beside the target, then renamed onto it (the target of a
    symlink; an existing file keeps its permission bits). DataError naming the file when it cannot be written."""
    real = target(path)
    name = f"{option} {path}" if option else str(path)
    tmp = None
    try:
        try:
            keep = stat.S_IMODE(real.stat().st_mode)
        except FileNotFoundError:
            keep = None
        fd, tmp = tempfile.mkstemp(prefix=f".{real.name}.", suffix=".tmp", dir=real.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        if keep is not None:
            os.chmod(tmp, keep)
        os.replace(tmp, real)
        tmp = None
    except OSError as exc:
        raise DataError(f"{name}: cannot write: {exc.strerror or exc}; the file was left as it was") from None
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
