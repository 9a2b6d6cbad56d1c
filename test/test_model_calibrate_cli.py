"""`isolation-monitor calibrate` on modal tables: the as-built file it writes (schema, comments, provenance) and
one clear line with exit 2 for each kind of bad input."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from isolation_monitor.cli import main
from isolation_monitor.core.model.calibrate import model_modes
from isolation_monitor.core.model.parameters import parameter_set
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.io.config import default_facility_path, load_facility, share_dir

PAPER_TABLE = share_dir() / "config" / "modal_tables" / "paper_table1_test.yaml"


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(["calibrate", *args])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str, *fragments: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("isolation-monitor calibrate: error: "), err
    for f in fragments:
        assert f in lines[0], lines[0]


def write_csv(path: Path, model: RigidBodyModel, sensors: int | None = None) -> None:
    """The model's modes as a CSV modal table with shapes (optionally at only the first `sensors` sensors)."""
    mm = model_modes(model)
    names = model.facility.sensor_names[:sensors]
    cols = [f"{n}{a}" for n in names for a in "xyz"]
    rows = ["# a commissioning test made with another tool", "frequency_hz,frequency_std_hz,damping_ratio,"
            + ",".join(cols)]
    for f, z, u in zip(mm.frequency_hz, mm.damping_ratio, mm.shapes, strict=True):
        rows.append(f"{f:.6f},{0.002 * f:.6f},{z:.4f}," + ",".join(f"{x:.6f}" for x in u[:len(cols)]))
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


def test_paper_table_gives_a_loadable_as_built_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    design = default_facility_path()
    before = hashlib.sha256(design.read_bytes()).hexdigest()
    out = tmp_path / "asbuilt.yaml"
    code, text, _ = run(capsys, str(PAPER_TABLE), "--out", str(out), "--json", str(tmp_path / "c.json"),
                        "--report", str(tmp_path / "report"))
    assert code == 0
    # frequencies only: one kz for all supports by default; the paper's mode 6 (1.97 Hz, like mode 5) misfits
    assert "kz[all]" in text and "kz[+x+y]" not in text and "warning: the calibrated model still misses" in text
    assert hashlib.sha256(design.read_bytes()).hexdigest() == before  # the design is never changed
    fac = load_facility(out)
    assert fac.model_kind == "calibrated" and fac.calibration is not None
    assert "paper_table1_test.yaml" in fac.calibration.recordings[0] and fac.calibration.design == str(design)
    body = out.read_text(encoding="utf-8")
    assert "box: [9.0, 2.5, 2.5]" in body  # the design's items keep their form
    assert "kx[all] x " in body and "on design 2.47e+06" in body and "from paper_table1_test.yaml" in body
    doc = json.loads((tmp_path / "c.json").read_text())
    assert [m["measured_hz"] for m in doc["modes"]] == [1.27, 1.32, 1.38, 1.84, 1.97, 1.97]
    assert (tmp_path / "report" / "index.html").is_file() and (tmp_path / "report" / "parameters.png").is_file()


def test_csv_table_with_shapes_recovers_the_as_built_state(tmp_path: Path, model: RigidBodyModel,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    pset = parameter_set(model.facility)
    theta = pset.design.copy()
    theta[:6] = np.log([0.85, 0.9, 1.1, 0.95, 1.05, 0.92])
    truth = RigidBodyModel.from_facility(pset.apply(theta))
    table = tmp_path / "modes.csv"
    write_csv(table, truth)
    code, _, _ = run(capsys, str(table), "--out", str(tmp_path / "a.yaml"), "--json", str(tmp_path / "a.json"))
    assert code == 0
    got = {p["name"]: p for p in json.loads((tmp_path / "a.json").read_text())["parameters"]}
    for name, factor in zip(pset.names[:6], np.exp(theta[:6]), strict=True):
        assert got[name]["value"] == pytest.approx(factor, abs=0.02)
        assert got[name]["interval_95"][0] <= factor <= got[name]["interval_95"][1]
    calibrated = RigidBodyModel.from_facility(load_facility(tmp_path / "a.yaml"))
    assert np.allclose(model_modes(calibrated).frequency_hz, model_modes(truth).frequency_hz, rtol=2e-3)


def test_table_with_another_sensor_count_is_refused(tmp_path: Path, model: RigidBodyModel,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    table = tmp_path / "three.csv"
    write_csv(table, model, sensors=3)
    code, _, err = run(capsys, str(table), "--out", str(tmp_path / "a.yaml"))
    one_line_error(code, err, "three.csv", "3 sensors", "the facility has 4")
    bad = tmp_path / "short.yaml"
    bad.write_text(yaml.safe_dump({"modes": [{"frequency_hz": 1.3, "shape": [1.0] * 9}]}), encoding="utf-8")
    code, _, err = run(capsys, str(bad), "--out", str(tmp_path / "a.yaml"))
    one_line_error(code, err, "modes[0].shape", "9 shape values, expected 12")


def test_table_of_another_facility_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    named = tmp_path / "named.yaml"
    named.write_text("facility: small-shaker-block\nmodes:\n  - {frequency_hz: 1.3}\n", encoding="utf-8")
    code, _, err = run(capsys, str(named), "--out", str(tmp_path / "a.yaml"))
    one_line_error(code, err, "small-shaker-block", "wrong --facility?")
    foreign = tmp_path / "foreign.yaml"
    rows = [{"frequency_hz": f} for f in (4.0, 5.2, 6.1, 7.7, 8.4, 9.9)]
    foreign.write_text(yaml.safe_dump({"modes": rows}), encoding="utf-8")
    code, _, err = run(capsys, str(foreign), "--out", str(tmp_path / "a.yaml"))
    one_line_error(code, err, "resemble a mode of the design model", "is this data from that facility?")
    assert not (tmp_path / "a.yaml").exists()


def test_unidentifiable_parameters_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text("parameters:\n  - {damping: all}\n", encoding="utf-8")
    code, _, err = run(capsys, str(PAPER_TABLE), "--out", str(tmp_path / "a.yaml"), "--parameters", str(spec))
    one_line_error(code, err, "the data determine none of the parameters", "cxyz[all]")


@pytest.mark.parametrize(("extra", "fragments"), [
    (["--parameters", "SPEC"], ("spec.yaml", "parameters[0].stiffness", "no support named 'S77'")),
    (["--out", "DESIGN"], ("that is the design file",)),
    (["--out", "EXISTS"], ("file exists", "--force")),
    (["--rate", "-5"], ("--rate must lie in (0, 20000] Hz", "got -5")),  # the rule of every driver (core/settings.py)
])
def test_bad_options_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str],
                                  fragments: tuple[str, ...]) -> None:
    (tmp_path / "spec.yaml").write_text("parameters:\n  - {stiffness: [S77]}\n", encoding="utf-8")
    (tmp_path / "exists.yaml").write_text("x: 1\n", encoding="utf-8")
    subst = {"SPEC": str(tmp_path / "spec.yaml"), "DESIGN": str(default_facility_path()),
             "EXISTS": str(tmp_path / "exists.yaml")}
    args = [str(PAPER_TABLE), "--out", str(tmp_path / "a.yaml")]
    args += [subst.get(x, x) for x in extra]
    code, _, err = run(capsys, *args)
    one_line_error(code, err, *fragments)


def test_a_table_and_bags_together_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    second = tmp_path / PAPER_TABLE.name  # another file: the same path twice is refused as given twice
    second.write_bytes(PAPER_TABLE.read_bytes())
    code, _, err = run(capsys, str(PAPER_TABLE), str(second), "--out", str(tmp_path / "a.yaml"))
    one_line_error(code, err, "either one modal table or recordings")


def test_too_few_modes_give_a_partial_fit_with_a_warning(tmp_path: Path, model: RigidBodyModel,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    table = tmp_path / "two.csv"
    write_csv(table, model)
    lines = table.read_text(encoding="utf-8").splitlines()
    table.write_text("\n".join(lines[:2] + lines[5:7]) + "\n", encoding="utf-8")  # surge and sway only
    code, text, _ = run(capsys, str(table), "--out", str(tmp_path / "a.yaml"))
    line = next(x for x in text.splitlines() if "warning: not measured, so not fitted: model mode" in x)
    # Each mode it could not fit, with its frequency and the fit's 95 % interval; the measured ones not.
    assert code == 0 and all(re.search(rf"{k} \({m}\) [0-9.]+ Hz ± [0-9.]+ % \(95 %\)", line)
                             for k, m in ((1, "pitch"), (2, "roll"), (3, "heave"), (6, "yaw")))
    assert "(surge)" not in line and "(sway)" not in line
    assert "determined by the prior, not the data: kz[" in text
    one = tmp_path / "none.yaml"
    one.write_text("modes: []\n", encoding="utf-8")
    code, _, err = run(capsys, str(one), "--out", str(tmp_path / "b.yaml"))
    one_line_error(code, err, "none.yaml", "the table lists no mode")
