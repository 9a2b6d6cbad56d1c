"""io/layout.py: the numeric mode table round-trips exactly."""

from __future__ import annotations

import numpy as np
import pytest

from isolation_monitor.core.errors import DataError
from isolation_monitor.core.results import IdentifiedMode
from isolation_monitor.io.layout import (
    Dimension,
    ModeTable,
    identified_table,
    predicted_table,
)


def test_predicted_table_layout(model):
    modes = model.damped_modes()
    table = predicted_table(modes, model.sensor_map(), model.facility.sensor_names)
    dims, data = table.to_layout()
    assert dims[0] == Dimension("mode", 6, 6 * len(table.fields))
    assert dims[1].label.split(",")[:3] == ["index", "frequency_hz", "damping_ratio"]
    assert dims[1].size == dims[1].stride == 3 + 6 + 12
    # row-major: data[i * stride1 + j]
    j = table.fields.index("frequency_hz")
    assert data[2 * dims[1].stride + j] == modes[2].frequency_hz
    back = ModeTable.from_layout(dims, data)
    assert back.sensor_names == ("A1", "A2", "A3", "A4")
    np.testing.assert_array_equal(back.values, table.values)
    np.testing.assert_allclose(back.sensor_shapes()[0], model.sensor_map() @ modes[0].shape)


def test_identified_table_is_sorted_and_has_uncertainties(model):
    h = model.sensor_map()
    modes = [IdentifiedMode(2.0, 0.02, np.eye(6)[0], 0.01, 0.003, 0.99),
             IdentifiedMode(1.0, 0.03, np.eye(6)[1], 0.02, 0.004, 0.97)]
    table = identified_table(modes, h, model.facility.sensor_names)
    assert table.column("frequency_hz").tolist() == [1.0, 2.0]
    assert table.column("frequency_std_hz").tolist() == [0.02, 0.01]
    assert table.column("index").tolist() == [1, 2]
    empty = identified_table([], h, model.facility.sensor_names)
    dims, data = empty.to_layout()
    assert dims[0].size == 0 and data == [] and ModeTable.from_layout(dims, data).n_modes == 0


def test_inconsistent_layout_is_refused():
    with pytest.raises(DataError, match="inconsistent"):
        ModeTable.from_layout([Dimension("mode", 2, 6), Dimension("a,b,c", 3, 3)], [1.0] * 5)
    with pytest.raises(DataError, match="not a mode table"):
        ModeTable.from_layout([Dimension("x", 1, 1)], [1.0])
    with pytest.raises(DataError, match="no field"):
        ModeTable(("a",), np.zeros((1, 1))).column("b")
