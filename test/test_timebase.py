"""The one time rule (core/timebase.py): stamps since boot are never shown as 1970 dates, Unix time always as UTC,
and one sensor whose clock disagrees with the others' is found."""

from isolation_monitor.cli import main
from isolation_monitor.core.timebase import clock_outliers, is_unix_time, stamp_text
from isolation_monitor.io.analysis import RecordingResult, format_recording


def test_stamps_since_boot_read_as_seconds_and_unix_time_as_utc():
    assert not is_unix_time(1234.5) and is_unix_time(1.7e9)
    assert stamp_text(1234.5) == "1234 s (data clock)"
    assert stamp_text(1300.0, 1234.5) == "66 s"
    assert stamp_text(1767225600.0) == "2026-01-01 00:00:00 UTC"
    assert stamp_text(1767225660.0, 1767225600.0) == "2026-01-01 00:01:00 UTC"  # the axis' start decides the form
    line = format_recording(RecordingResult("boot", ("b.mcap",), first_stamp_s=12.0, last_stamp_s=612.0), 1, 2)
    assert "1970" not in line and "12 s (data clock)" in line


def test_one_sensor_on_another_clock_is_the_outlier():
    off, anchor = clock_outliers({0: 15.0, 1: 15.2, 2: 1.7e9, 3: 14.9})
    assert off == {2} and anchor == 14.9
    assert clock_outliers({0: 15.0}) == (set(), 15.0)


def test_an_archive_stamped_since_boot_shows_no_1970_date(tmp_path, capsys):
    bags = []
    for k, start in enumerate((1000.0, 5000.0)):  # two recordings stamped since boot, an hour apart
        bag = tmp_path / f"boot_{k}.mcap"
        assert main(["simulate", "--duration", "50", "--rate", "100", "--start-time", str(start), "--seed", str(k),
                     "--out", str(bag), "--quiet"]) == 0
        bags.append(str(bag))
    capsys.readouterr()
    report = tmp_path / "report"
    assert main(["analyze", *bags, "--window", "20", "--jobs", "1", "--report", str(report)]) == 0
    out = capsys.readouterr().out
    assert "recording 1/2" in out and "(data clock)" in out
    html = (report / "index.html").read_text(encoding="utf-8")
    assert "1970" not in out and "1970" not in html
