import numpy as np
import pytest

from envs import observation as O


def test_make_sets_named_fields_and_defaults_the_other_present():
    o = O.make(own_speed=10.0, other_time_to_conflict=2.5)
    assert o.shape == (O.SIZE,) and o.dtype == np.float32
    assert o[O.OWN_SPEED] == 10.0 and o[O.OTHER_TIME_TO_CONFLICT] == 2.5 and o[O.OTHER_PRESENT] == 1.0
    assert np.count_nonzero(o) == 3
    assert O.make(other_present=0.0)[O.OTHER_PRESENT] == 0.0
    with pytest.raises(ValueError, match="unknown observation field 'own_sped'"):
        O.make(own_sped=1.0)
