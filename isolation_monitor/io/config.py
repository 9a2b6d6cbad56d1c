"""Reading facility files (YAML) into validated `Facility` objects, with one-line errors."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Hashable
from pathlib import Path

import yaml

from ..core.errors import FacilityError
from ..core.limits import MAX_FACILITY_BYTES
from ..core.model.facility import Facility
from ..core.model.validate import facility_from_mapping

PACKAGE = "isolation_monitor"


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads YAML 1.2 floats such as 2.47e6 (YAML 1.1 wants 2.47e+6) and refuses a key
    given twice in one mapping (plain PyYAML silently keeps the last one)."""

    def construct_mapping(self, node: yaml.Node, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if isinstance(key, Hashable):
                    if key in seen:
                        raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}",
                                                                key_node.start_mark)
                    seen.add(key)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def share_dir() -> Path:
    """The package's data directory: the source tree when run from it, else the installed ROS share dir."""
    source_tree = Path(__file__).resolve().parents[2]
    if (source_tree / "config" / "facilities").is_dir():
        return source_tree
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE))
    except (ImportError, LookupError, OSError):
        return source_tree


def default_facility_path() -> Path:
    """The bundled reference facility (the paper's 350 t shaker block)."""
    return share_dir() / "config" / "facilities" / "spacecraft_shaker_350t.yaml"


def load_yaml(path: str | Path, what: str = "file", max_bytes: int = MAX_FACILITY_BYTES) -> object:
    """Parse a YAML file; any problem becomes one FacilityError line naming the file. A file over `max_bytes` is
    refused before parsing (PyYAML takes minutes and gigabytes over tens of MB)."""
    p = Path(path)
    if not p.is_file():
        raise FacilityError(f"{what} not found" if not p.exists() else f"{what} is not a regular file",
                            source=str(p))
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise FacilityError(f"cannot read: {exc.strerror or exc}", source=str(p)) from None
    if size > max_bytes:
        raise FacilityError(f"{what} is {size / 2**20:.1f} MiB; at most {max_bytes / 2**20:g} MiB is read (is it the "
                            f"right file?)", source=str(p))
    try:
        with p.open(encoding="utf-8") as fh:
            return yaml.load(fh, Loader=_Loader)
    except RecursionError:
        raise FacilityError("not valid YAML: nested too deeply", source=str(p)) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise FacilityError(f"not valid YAML: {problem}", source=str(p), key=where) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FacilityError(f"cannot read: {exc}", source=str(p)) from None


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes (hex), as `sha256sum` prints it: names exactly which file a result came
    from."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_facility(path: str | Path) -> Facility:
    """Load and validate a facility file."""
    return facility_from_mapping(load_yaml(path, "facility file"), source=str(path))
