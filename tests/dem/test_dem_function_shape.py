"""Shape of the DEM reference code: the saved sums' layout, no function over 80 lines."""

import ast
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_pymunk_sums_keep_the_saved_state_layout():
    pe = pytest.importorskip("dem_reference.engines.pymunk_engine")
    a = np.array([1.5, 2.0, -3.25, 4.0, 17.0, 3.0])
    s = pe._Sums.from_array(a)
    assert (s.wall_fy, s.sigma_xx, s.sigma_xy, s.sigma_yy, s.steps, s.stress_samples) == tuple(a)
    assert s.to_array().tobytes() == a.tobytes()
    assert pe._Sums().to_array().tobytes() == np.zeros(6).tobytes()


@pytest.mark.parametrize("path", ["dem_reference/engines/pymunk_engine.py", "dem_reference/clusters.py"])
def test_no_function_over_80_lines(path):
    tree = ast.parse((ROOT / path).read_text())
    long = [(n.name, n.end_lineno - n.lineno + 1) for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > 80]
    assert not long, long
