"""The estimators' grid index: the fast path equals float floor division exactly."""

import numpy as np
import pytest

from agent.estimators import _cell_index


@pytest.mark.parametrize("cell_m", [2.0, 0.5, 4.0, 1.0, 3.0, 0.3])
def test_cell_index_equals_floor_division(cell_m):
    rng = np.random.default_rng(0)
    offsets = np.concatenate(
        [
            rng.uniform(-200.0, 200.0, 20000),
            np.arange(-10, 11) * cell_m,  # exact multiples: the cell boundaries
            np.nextafter(np.arange(-10, 11) * cell_m, -np.inf),  # just below them
            [0.0, -0.0, 1e-300, -1e-300],
        ]
    )
    np.testing.assert_array_equal(
        _cell_index(offsets, cell_m), (offsets // cell_m).astype(np.int64)
    )
