"""The fast helpers give numpy's answers: column reductions, the small-integer stable sort."""

import numpy as np

from pinpose.arrays import col_max, col_mean, col_min


def test_column_reductions_match_numpy():
    rng = np.random.default_rng(3)
    for shape in ((1, 3), (7, 2), (50_001, 3)):
        a = rng.normal(size=shape) * 300 + 50
        assert np.array_equal(col_min(a), a.min(axis=0)) and np.array_equal(col_max(a), a.max(axis=0))
        assert np.allclose(col_mean(a), a.mean(axis=0), rtol=0, atol=1e-9)
    view = rng.normal(size=(1000, 3))[::3]  # strided rows
    assert np.array_equal(col_min(view), view.min(axis=0))
    ints = rng.integers(-5, 9, size=(100, 2))
    assert np.array_equal(col_max(ints), ints.max(axis=0)) and col_max(ints).dtype == ints.dtype


def test_stable_argsort_small_is_numpys_stable_sort():
    from pinpose.arrays import stable_argsort_small

    rng = np.random.default_rng(2)
    key = rng.integers(0, 40, 3000)  # many ties: the input order must be kept among them
    assert np.array_equal(stable_argsort_small(key, 40), np.argsort(key, kind="stable"))
    big = rng.integers(0, 70_000, 3000)  # too wide for 16 bits
    assert np.array_equal(stable_argsort_small(big, 70_000), np.argsort(big, kind="stable"))
