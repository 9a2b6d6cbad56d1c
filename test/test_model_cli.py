"""`isolation-monitor model` as a user meets it: the tables, the JSON, and one clear line for each bad file."""

import json

import numpy as np
import pytest
from model_builders import block_mapping, frequencies, model_of, reference_mapping, write_yaml

from isolation_monitor.cli import main
from isolation_monitor.core.model.paper import TABLE1


def test_default_is_the_reference_with_table1_beside_ours(capsys):
    assert main(["model"]) == 0
    out = capsys.readouterr().out
    assert "spacecraft-shaker-350t" in out and "Table 1" in out
    for row in TABLE1:
        assert f"{row.math_hz:.3f}" in out
    assert "1.36-1.40" in out
    assert "requirements.max_frequency_hz 3 Hz: OK" in out
    for word in ("mass", "CG", "inertia", "zeta", "label"):
        assert word in out


def test_json_has_the_contract_keys_and_modes_sorted(capsys):
    assert main(["model", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {"mass_kg", "cg_m", "inertia_kgm2", "modes"} <= set(data)
    assert data["mass_kg"] == pytest.approx(350_000.0)
    assert np.shape(data["cg_m"]) == (3,) and np.shape(data["inertia_kgm2"]) == (3, 3)
    modes = data["modes"]
    assert [m["index"] for m in modes] == [1, 2, 3, 4, 5, 6]
    f = [m["frequency_hz"] for m in modes]
    assert f == sorted(f)
    for m in modes:
        assert {"index", "frequency_hz", "damping_ratio", "label", "shape"} <= set(m)
        assert len(m["shape"]) == 6 and 0 < m["damping_ratio"] < 0.1
    np.testing.assert_allclose(sorted(m["undamped_frequency_hz"] for m in modes),
                               frequencies(model_of(reference_mapping())), rtol=1e-12)
    assert len(data["paper_table1"]) == 6
    iso = data["predicted_isolation"]
    assert iso["requirement_db"] == -20.0 and iso["band_hz"] == [5.0, 2000.0]
    assert iso["worst_frequency_hz"] == pytest.approx(5.0) and not iso["meets_requirement"]
    assert data["floor_sensors"] == [] and data["foundation"] is None


def test_floor_sensors_and_the_foundation_are_listed(capsys):
    from isolation_monitor.io.config import default_facility_path

    path = default_facility_path().with_name("spacecraft_shaker_350t_floor.yaml")
    assert main(["model", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["floor_sensors"] == ["F1", "F2"]
    assert data["foundation"]["mass_kg"] == pytest.approx(3.0e6)
    np.testing.assert_allclose(data["foundation"]["natural_frequency_hz"], [8.0, 8.0, 10.0], rtol=0.01)
    assert main(["model", str(path)]) == 0
    out = capsys.readouterr().out
    assert "floor sensors F1, F2" in out and "foundation 3000 t" in out
    assert "force transmissibility into the foundation over 5-2000 Hz" in out


def test_output_into_a_closed_pipe_is_not_an_error():
    import subprocess
    import sys

    # `true` exits without reading, so by the time the tables are written the pipe has no reader (EPIPE)
    cmd = f"{sys.executable} -m isolation_monitor.cli model | true"
    done = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True, text=True, timeout=60)
    assert done.stderr == "" and done.returncode == 0


def test_other_facility_gets_no_paper_table(tmp_path, capsys):
    path = write_yaml(tmp_path, block_mapping(z0=-0.4))
    assert main(["model", str(path)]) == 0
    out = capsys.readouterr().out
    assert "Table 1" not in out and "test-block" in out
    assert main(["model", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert "paper_table1" not in data
    assert any("+" in m["label"] for m in data["modes"])  # coupled translation-rocking modes


def test_exceeded_frequency_limit_is_reported(tmp_path, capsys):
    mapping = block_mapping(z0=-0.4)
    mapping["requirements"]["max_frequency_hz"] = 1.0
    assert main(["model", str(write_yaml(tmp_path, mapping))]) == 0
    assert "1 Hz: NOT MET" in capsys.readouterr().out


def _set(mapping: dict, path: tuple, value: object) -> dict:
    node = mapping
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return mapping


def _rename(mapping: dict, group: str, index: int, old: str, new: str) -> dict:
    item = mapping[group][index]
    item[new] = item.pop(old)
    return mapping


def _vertical_only(mapping: dict) -> dict:
    for s in mapping["supports"]:
        s["stiffness"] = [0.0, 0.0, s["stiffness"][2]]
    return mapping


BAD_MAPPINGS = {
    "unknown key": (lambda m: _rename(m, "bodies", 0, "mass", "mas"), "bodies[0].mas",
                    "unknown key 'mas'; did you mean 'mass'?"),
    "misspelt support key": (lambda m: _rename(m, "supports", 0, "stiffness", "stifness"), "supports[0].stifness",
                             "did you mean 'stiffness'?"),
    "unknown top-level key": (lambda m: {**m, "requirement": {}}, "requirement", "did you mean 'requirements'?"),
    "wrong shape": (lambda m: _set(m, ("supports", 1, "position"), [1.0, 2.0]), "supports[1].position",
                    "expected a list of 3 numbers"),
    "not a number": (lambda m: _set(m, ("sensors", 0, "position"), [1.0, "two", 3.0]), "sensors[0].position[1]",
                     "expected a number"),
    "negative mass": (lambda m: _set(m, ("bodies", 0, "mass"), -5.0), "bodies[0].mass", "must be positive"),
    "zero mass": (lambda m: _set(m, ("bodies", 0, "mass"), 0), "bodies[0].mass", "must be positive"),
    "non-symmetric inertia": (
        lambda m: _set(m, ("bodies", 0), {"name": "b", "mass": 10.0, "center": [0, 0, 0],
                                          "inertia": [[2.0, 0.5, 0], [0, 2.0, 0], [0, 0, 2.0]]}),
        "bodies[0].inertia", "not symmetric"),
    "non-positive-definite inertia": (
        lambda m: _set(m, ("bodies", 0), {"name": "b", "mass": 10.0, "center": [0, 0, 0],
                                          "inertia": [[2.0, 0, 0], [0, -1.0, 0], [0, 0, 2.0]]}),
        "bodies[0].inertia", "not positive definite"),
    "inertia of no real body": (
        lambda m: _set(m, ("bodies", 0), {"name": "b", "mass": 10.0, "center": [0, 0, 0],
                                          "inertia": [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 5.0]]}),
        "bodies[0].inertia", "no real body"),
    "inertia of the wrong shape": (
        lambda m: _set(m, ("bodies", 0), {"name": "b", "mass": 10.0, "center": [0, 0, 0], "inertia": [1, 2, 3]}),
        "bodies[0].inertia", "3x3"),
    "negative stiffness": (lambda m: _set(m, ("supports", 2, "stiffness"), [1e5, -1e5, 1e5]),
                           "supports[2].stiffness[1]", "must not be negative"),
    "negative damping": (lambda m: _set(m, ("supports", 2, "damping"), [0, 0, -3.0]),
                         "supports[2].damping[2]", "must not be negative"),
    "singular stiffness": (_vertical_only, "supports", "unrestrained (surge, sway, yaw)"),
    "duplicate support name": (lambda m: _set(m, ("supports", 3, "name"), "S1"), "supports[3].name",
                               "duplicate name 'S1' (also supports[0])"),
    "duplicate sensor topic": (lambda m: _set(m, ("sensors", 1, "topic"), "/test/a1/imu"), "sensors[1].topic",
                               "duplicate topic"),
    "one sensor only": (lambda m: _set(m, ("sensors",), m["sensors"][:1]), "sensors",
                        "observe only 3 of the 6 rigid-body motions"),
    "sensors on one line": (lambda m: _set(m, ("sensors", 2, "position"), [2.0, 0.0, 0.5]), "sensors",
                            "observe only 5 of the 6 rigid-body motions"),
    "no sensors": (lambda m: _set(m, ("sensors",), []), "sensors", "at least one entry is needed"),
    "missing key": (lambda m: m.pop("bodies") and m, "top level", "missing required key 'bodies'"),
    "bad topic name": (lambda m: _set(m, ("sensors", 0, "topic"), "a1//imu"), "sensors[0].topic",
                       "must not contain '//'"),
    "non-ASCII topic": (lambda m: _set(m, ("sensors", 0, "topic"), "/isolation_block/ä1/imu"), "sensors[0].topic",
                        "may hold only ASCII letters"),
    "file is a list": (lambda m: [m["name"], m["bodies"]], "top level", "expected a mapping"),
}


def _one_error_line(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert captured.err.startswith("isolation-monitor model: error: ")
    return captured.err


@pytest.mark.parametrize("case", list(BAD_MAPPINGS))
def test_bad_facility_is_one_line_naming_file_key_and_problem(case, tmp_path, capsys):
    mutate, key, problem = BAD_MAPPINGS[case]
    path = write_yaml(tmp_path, mutate(block_mapping()))
    err = _one_error_line(capsys, ["model", str(path)])
    assert f"{path}: {key}: " in err
    assert problem in err


def test_invalid_yaml_names_file_and_line(tmp_path, capsys):
    path = tmp_path / "broken.yaml"
    path.write_text("name: x\nbodies: [{name: a, mass: 1\nsupports: []\n", encoding="utf-8")
    err = _one_error_line(capsys, ["model", str(path)])
    assert f"{path}: line " in err and "not valid YAML" in err


def test_duplicate_yaml_key_is_refused(tmp_path, capsys):
    path = tmp_path / "twice.yaml"
    text = write_yaml(tmp_path, block_mapping()).read_text() + "name: again\n"
    path.write_text(text, encoding="utf-8")
    err = _one_error_line(capsys, ["model", str(path)])
    assert str(path) in err and "duplicate key 'name'" in err


def test_missing_file(tmp_path, capsys):
    path = tmp_path / "nope.yaml"
    err = _one_error_line(capsys, ["model", str(path)])
    assert f"{path}: " in err and "not found" in err


def test_empty_file(tmp_path, capsys):
    path = tmp_path / "empty.yaml"
    path.write_text("", encoding="utf-8")
    err = _one_error_line(capsys, ["model", str(path)])
    assert f"{path}: top level: " in err and "empty file" in err
