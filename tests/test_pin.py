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
