"""Fault campaign v2, files and options a demanding operator gets wrong (docs/reliability.md, issue 24): facility
files that are missing, empty, binary, of the wrong shape or with impossible values, and command options that are
not numbers or out of range. Each is one line on stderr and exit status 2, before any recording is opened (the
recording named here does not exist: a refusal that came after reading would say so instead)."""

from __future__ import annotations

import re

import pytest

from isolation_monitor.cli import main
from isolation_monitor.io.config import default_facility_path

REFERENCE = default_facility_path().read_text()


def _sub(pattern: str, repl: str) -> str:
    text, n = re.subn(pattern, repl, REFERENCE, count=1)
    assert n == 1
    return text


FACILITIES = {
    "missing": (None, "facility file not found"),
    "folder": ("<dir>", "facility file is not a regular file"),
    "empty": ("", "got an empty file"),
    "binary": (b"\xbe\xef\x00\x01" * 500, "cannot read: 'utf-8' codec can't decode"),
    "a list at the top": ("- 1\n- 2\n", "top level: expected a mapping of keys"),
    "tab indentation": (REFERENCE.replace("  - {name: A1", "\t- {name: A1", 1), "found character '\\t'"),
    "two sensors named A1": (REFERENCE.replace("  - {name: A2,", "  - {name: A1,", 1),
                             "sensors[1].name: duplicate name 'A1' (also sensors[0])"),
    "two sensors on one topic": (REFERENCE.replace("isolation_block/a2/imu", "isolation_block/a1/imu", 1),
                                 "sensors[1].topic: duplicate topic '/isolation_block/a1/imu'"),
    "two supports named S01": (REFERENCE.replace("name: S02", "name: S01", 1), "duplicate name 'S01'"),
    "mass .nan": (_sub(r"mass: [0-9.e+]+", "mass: .nan"), "bodies[0].mass: expected a finite number, got nan"),
    "mass -5": (_sub(r"mass: [0-9.e+]+", "mass: -5"), "bodies[0].mass: must be positive, got -5"),
    "mass 'heavy'": (_sub(r"mass: [0-9.e+]+", "mass: heavy"), "bodies[0].mass: expected a number, got 'heavy'"),
    "no sensors": (re.sub(r"sensors:\n(  - .*\n)+", "sensors: []\n", REFERENCE, count=1),
                   "sensors: at least one entry is needed, got an empty list"),
}


@pytest.mark.parametrize("case", list(FACILITIES))
def test_a_bad_facility_file_is_one_line(tmp_path, capsys, case):
    content, expect = FACILITIES[case]
    path = tmp_path / "facility.yaml"
    if content == "<dir>":
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content, encoding="utf-8")
    for argv in (["model", str(path)], ["analyze", str(tmp_path / "no_bag"), "--facility", str(path)]):
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
        assert expect in err, err


def test_a_facility_file_with_a_utf8_byte_order_mark_is_read(tmp_path, capsys):
    """Windows editors write one: the file is the same facility."""
    path = tmp_path / "bom.yaml"
    path.write_bytes(b"\xef\xbb\xbf" + REFERENCE.encode())
    assert main(["model", str(path)]) == 0
    assert "Pit. & Roll." in capsys.readouterr().out


@pytest.mark.parametrize(("option", "expect"), [
    ("--window nan", "--window must be a finite number, got nan"),
    ("--window inf", "--window must be a finite number, got inf"),
    ("--window 0", "--window must lie in (0, 86400] s, got 0 s"),
    ("--overlap -0.1", "--overlap must lie in [0, 0.95], got -0.1"),
    ("--overlap nan", "--overlap must be a finite number, got nan"),
    ("--rate 0", "--rate must lie in (0, 20000] Hz, got 0 Hz"),
    ("--rate -25", "--rate must lie in (0, 20000] Hz, got -25 Hz"),
    ("--rate nan", "--rate must be a finite number, got nan"),
    ("--false-alarm-days 0", "must be a finite number of days > 0, got 0.0"),
    ("--false-alarm-days nan", "must be a finite number of days > 0, got nan"),
    ("--false-alarm-days inf", "must be a finite number of days > 0, got inf"),
    ("--jobs 0", "--jobs must be at least 1, got 0"),
    ("--threshold mac_warn=abc", "'abc' is not a valid value for mac_warn"),
    ("--threshold nosuch=1", "expected NAME=VALUE with NAME one of"),
    ("--threshold mac_warn", "expected NAME=VALUE with NAME one of"),
    ("--threshold mac_error=0.9", "mac_error (0.9) must not exceed mac_warn (0.8)"),
])
def test_an_option_out_of_range_or_not_a_number_is_one_line_before_any_reading(tmp_path, capsys, option, expect):
    code = main(["analyze", str(tmp_path / "no_bag"), *option.split()])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and expect in err, err
