"""The two math backends agree (aseq_marl.model.ops)."""

import math

import numpy as np

from aseq_marl.model.ops import ARRAY, SCALAR


def test_sigmoid_backends_agree_and_never_overflow():
    z = np.array([-1e308, -800.0, -30.0, -1.0, -1e-300, 0.0, 1e-300, 0.7, 30.0, 800.0, 1e308])
    arr = ARRAY.sigmoid(z)
    sca = np.array([SCALAR.sigmoid(float(x)) for x in z])
    np.testing.assert_allclose(arr, sca, rtol=1e-15, atol=0)
    assert np.all((arr >= 0) & (arr <= 1)) and arr[5] == 0.5 == SCALAR.sigmoid(0.0)
    assert math.isclose(SCALAR.sigmoid(2.0), 1 / (1 + math.exp(-2.0)))
    assert math.isclose(SCALAR.sigmoid(-2.0) + SCALAR.sigmoid(2.0), 1.0, rel_tol=1e-15)
