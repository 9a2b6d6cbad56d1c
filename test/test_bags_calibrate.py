"""`calibrate` on recorded bags end to end: a block built softer than its drawings (the issue's as-built state),
recorded healthy; calibrated on one recording, a second one analysed with the as-built file is clean, while with
the design file `analyze` says the model does not fit and gives the calibrate command. Bad recordings: one line."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from isolation_monitor.cli import main
from isolation_monitor.core.model.calibrate import model_modes
from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.sim.simulate import Simulator
from isolation_monitor.io.bagwrite import write_simulation
from isolation_monitor.io.config import default_facility_path, load_facility

FS = 25.0
DURATION_S = 1800.0  # 5 windows of 600 s at 50 % overlap


@pytest.fixture(scope="module")
def as_built(model: RigidBodyModel) -> RigidBodyModel:
    k = np.array([0.8, 0.8, 0.96])
    fac = model.facility
    return RigidBodyModel.from_facility(fac.with_supports([replace(s, stiffness=s.stiffness * k)
                                                           for s in fac.supports]))


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory, as_built: RigidBodyModel) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("calib_bags")
    first, second = folder / "commissioning.mcap", folder / "later.mcap"
    for path, seed in ((first, 1), (second, 2)):
        write_simulation(Simulator(as_built, FS, seed=seed), path, DURATION_S, chunk_s=300.0)
    return first, second


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_calibrated_on_one_recording_the_next_is_clean(tmp_path: Path, recordings: tuple[Path, Path],
                                                       as_built: RigidBodyModel,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "asbuilt.yaml"
    code, text, _ = run(capsys, "calibrate", str(recordings[0]), "--out", str(out), "--quiet")
    assert code == 0, text
    assert "pooled over windows" in text and f"wrote {out}" in text
    calibrated = RigidBodyModel.from_facility(load_facility(out))
    f_true = model_modes(as_built).frequency_hz
    assert np.max(np.abs(model_modes(calibrated).frequency_hz / f_true - 1)) < 0.01
    code, text, _ = run(capsys, "analyze", str(recordings[1]), "--facility", str(out), "--json", "-", "--report",
                        str(tmp_path / "report"))
    assert code == 0
    page = (tmp_path / "report" / "index.html").read_text(encoding="utf-8")
    assert f"Model: calibrated model ({out}), calibrated " in page and str(recordings[0]) in page
    doc = json.loads(text)
    assert doc["model"]["kind"] == "calibrated" and doc["model"]["recordings"] == [str(recordings[0])]
    levels = [s["level"] for w in doc["windows"] for s in w["diagnostics"]]
    assert levels and set(levels) == {"OK"}, [s["message"] for w in doc["windows"] for s in w["diagnostics"]
                                              if s["level"] != "OK"]


def test_the_design_file_is_told_not_to_fit(recordings: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    code, text, _ = run(capsys, "analyze", str(recordings[1]), "--json", "-")
    assert code == 0
    d = json.loads(text)["diagnosis"]
    assert d["kind"] == "model" and "does not fit this facility" in d["message"]
    assert f"isolation-monitor calibrate RECORDING --facility {default_facility_path()}" in d["message"]


def test_a_recording_of_another_facility_is_refused(tmp_path: Path, recordings: tuple[Path, Path],
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other.yaml"
    other.write_text(default_facility_path().read_text(encoding="utf-8").replace(
        "name: spacecraft-shaker-350t", "name: other-block"), encoding="utf-8")
    code, _, err = run(capsys, "calibrate", str(recordings[0]), "--facility", str(other), "--out",
                       str(tmp_path / "a.yaml"), "--quiet")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "does not match this bag" in err and "'spacecraft-shaker-350t'" in err
    code, _, err = run(capsys, "calibrate", str(recordings[0]), "--window", "4000", "--out",
                       str(tmp_path / "a.yaml"), "--quiet")
    assert code == 2 and "shorter than one 4000 s analysis window" in err
    assert not (tmp_path / "a.yaml").exists()
