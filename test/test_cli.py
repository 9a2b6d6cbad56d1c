"""The isolation-monitor command as a user meets it: help texts and one-line errors."""

import subprocess
import sys

import pytest

from isolation_monitor.cli import COMMANDS, main


def test_top_level_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


@pytest.mark.parametrize("name", list(COMMANDS))
def test_each_command_has_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip()


def test_user_error_is_one_line_exit_2(tmp_path):
    missing = tmp_path / "nope.yaml"
    proc = subprocess.run([sys.executable, "-m", "isolation_monitor.cli", "model", str(missing)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1
    assert "Traceback" not in proc.stderr
    assert str(missing) in proc.stderr


def test_cli_help_does_not_import_rclpy():
    code = "import sys; from isolation_monitor.cli import build_parser; build_parser(); print('rclpy' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.stdout.strip() == "False", "building the CLI must stay fast: import rclpy only inside run()"


def test_an_output_folder_that_cannot_be_made_fails_before_the_analysis(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = subprocess.run([sys.executable, "-m", "isolation_monitor.cli", "analyze", "bags/healthy_baseline.mcap",
                           "--quiet", "--report", str(blocker / "report")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "--report" in proc.stderr and "summary" not in proc.stdout  # refused before any window ran


def test_json_goes_into_a_folder_made_for_it(tmp_path):
    out = tmp_path / "new" / "deeper" / "results.json"
    proc = subprocess.run([sys.executable, "-m", "isolation_monitor.cli", "analyze", "bags/healthy_baseline.mcap",
                           "--quiet", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert out.is_file()
