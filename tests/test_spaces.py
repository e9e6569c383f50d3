import numpy as np
import pytest

from backend.sim.aibo_spaces import ABSENT, AIBO_ACTUATION, AIBO_PERCEPTION, COLOURS, blob_slice
from backend.sim.spaces import Dim, Space, SpaceError


def test_aibo_spaces_match_table_3_3():
    assert len(AIBO_PERCEPTION) == 24
    assert len(AIBO_ACTUATION) == 10
    assert COLOURS == ("black", "orange", "green", "yellow", "blue", "white")
    for c in COLOURS:
        x, y, s = AIBO_PERCEPTION.names[blob_slice(c)]
        assert (x, y, s) == (f"{c}_x", f"{c}_y", f"{c}_size")
    assert AIBO_ACTUATION.dims[-1].kind == "discrete"


def test_absent_value_is_in_bounds_but_outside_visible_range():
    v = np.zeros(24)
    v[18:] = AIBO_PERCEPTION.low[18:]
    v[blob_slice("orange")] = ABSENT
    assert AIBO_PERCEPTION.contains(v)
    assert ABSENT[0] < -1.0 and ABSENT[2] == 0.0


def test_unit_maps_round_trip_and_hit_the_corners():
    rng = np.random.default_rng(0)
    for space in (AIBO_PERCEPTION, AIBO_ACTUATION):
        x = space.sample(rng)
        np.testing.assert_allclose(space.from_unit(space.to_unit(x)), x)
        np.testing.assert_allclose(space.to_unit(space.low), -1.0)
        np.testing.assert_allclose(space.to_unit(space.high), 1.0)


def test_check_rejects_bad_vectors():
    s = Space([Dim("a", -1, 1), Dim("b", 0, 2)])
    with pytest.raises(SpaceError, match="shape"):
        s.check([0.0])
    with pytest.raises(SpaceError, match="NaN"):
        s.check([np.nan, 1.0])
    with pytest.raises(SpaceError, match="out of bounds"):
        s.check([0.0, 3.0], bounds=True)
    np.testing.assert_array_equal(s.check([0.5, 1.5], bounds=True), [0.5, 1.5])


def test_dim_rejects_empty_range_and_duplicate_names():
    with pytest.raises(ValueError):
        Dim("a", 1.0, 1.0)
    with pytest.raises(ValueError):
        Space([Dim("a", 0, 1), Dim("a", 0, 1)])
