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


def test_a_small_chamfered_face_over_a_wide_washer_is_the_end_face():
    """The face holds 7 % of the washer's annulus (a light pin's flat face inside its chamfer, a
    washer 20 mm wider in radius): the highest peak with FACE_MIN_FRACTION (0.05 since stop 32) of the
    largest is the face, not the washer's top 4 mm under it (0.1 took the washer)."""
    from pinpose.pin import FACE_MIN_FRACTION, find_end_face_height

    rng = np.random.default_rng(4)
    washer = rng.normal(7.0, 0.1, 10_000)
    face = rng.normal(11.0, 0.1, 700)
    wall = rng.uniform(0.5, 11.0, 320)  # the pin's side wall, thin over every height
    h = np.concatenate([washer, face, wall])
    assert FACE_MIN_FRACTION == 0.05
    assert abs(find_end_face_height(h) - 11.0) < 0.3
    assert abs(find_end_face_height(h, min_fraction=0.1, flat_fraction=np.inf) - 7.0) < 0.3


def test_a_flat_face_over_a_plate_layer_and_a_washer_is_the_end_face():
    """The pin's group measured from a plate behind its own (stop 32, light 67000 scene 56): its own
    plate (100k points), the washer's top (38k) and the face (3.6k, 3.6 % of the largest) are all
    layers; the face is the flat layer standing over the washer (FACE_FLAT_FRACTION), a grease dome
    on the face is not (it is rough)."""
    from pinpose.pin import find_end_face_height

    rng = np.random.default_rng(5)
    plate = rng.normal(14.0, 0.1, 100_000)
    washer = rng.normal(21.5, 0.1, 38_000)
    face = rng.normal(25.0, 0.1, 3_600)
    wall = rng.uniform(3.0, 25.0, 8_000)
    h = np.concatenate([plate, washer, face, wall])
    assert abs(find_end_face_height(h) - 25.0) < 0.3
    assert abs(find_end_face_height(h, flat_fraction=np.inf) - 21.5) < 0.3  # the rule before stop 32
    dome = np.concatenate([plate, washer, rng.uniform(22.0, 26.0, 3_600), wall])  # grease over the washer's top
    assert abs(find_end_face_height(dome) - 21.5) < 0.3
