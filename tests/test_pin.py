import numpy as np

from pinpose.pin import band_mask, slice_band


def test_slabs_follow_corrected_eq14():
    s = slice_band(np.array([20.5, 24.9, 25.1, 33.0, 39.99]), 20.0, 40.0, 5.0)
    assert np.allclose(s.edges_mm, [20, 25, 30, 35, 40])
    assert s.counts.tolist() == [2, 1, 1, 1]
    assert s.best == 0


def test_slab_count_rounds_up_and_stays_equal():
    s = slice_band(np.array([1.0]), 0.0, 12.0, 5.0)
    assert len(s.counts) == 3 and np.allclose(np.diff(s.edges_mm), 4.0)


def test_band_excludes_plane_inliers_and_open_interval():
    h = np.array([0.1, 5.0, 10.0, 30.0, 45.0])
    m = band_mask(h, 5.0, 40.0, exclude=np.array([True, False, False, False, False]))
    assert m.tolist() == [False, False, True, True, False]


def test_lower_layer_height_finds_a_washer_top_under_the_face():
    from pinpose.pin import lower_layer_height

    rng = np.random.default_rng(0)
    wall = rng.uniform(0.0, 30.0, 3000)  # a side wall spreads thinly over every height
    washer = rng.normal(5.0, 0.05, 4000)  # a washer's top is a flat layer
    face = rng.normal(30.0, 0.05, 8000)
    top = lower_layer_height(np.r_[wall, washer, face], 30.0)
    assert top is not None and 5.0 <= top <= 6.0
    assert lower_layer_height(np.r_[wall, face], 30.0) is None


def test_stray_points_are_the_isolated_ones():
    from pinpose.pin import block_counts, stray_points

    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(np.arange(0, 60, 1.2), np.arange(0, 60, 1.2)), -1).reshape(-1, 2)
    surface = np.column_stack([g, rng.normal(0, 0.3, len(g))])  # a plane sampled at 1.2 mm
    surface = surface[rng.random(len(surface)) > 0.45]  # 45 % dropout
    stray = np.column_stack([rng.uniform(0, 60, (30, 2)), rng.uniform(15, 60, 30)])  # far off it
    pts = np.vstack([surface, stray])
    mask = stray_points(pts)
    assert not mask[: len(surface)].any() and mask[len(surface):].mean() > 0.9
    # block_counts against a brute-force count of the 3x3x3 blocks
    cell = np.floor((pts - pts.min(0)) / 3.0).astype(int)
    brute = np.array([(np.abs(cell - c).max(1) <= 1).sum() for c in cell[:: 37]])
    assert np.array_equal(block_counts(pts, 3.0)[:: 37], brute)
    assert np.array_equal(stray_points(pts), block_counts(pts, 3.0) < 3)  # the shortcut, the same answer
    assert stray_points(np.zeros((0, 3))).shape == (0,)
    # a cloud thinned to 7 mm before it came here: every point looks alone, so none is called stray
    sparse = np.column_stack([rng.uniform(0, 600, (5000, 2)), np.zeros(5000)])
    assert not stray_points(sparse).any()
