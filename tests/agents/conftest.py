"""Fixtures shared by the agents' tests."""

from __future__ import annotations

import numpy as np
import pytest

from envs import observation as O

TARGET_ACC = tuple(float(a) for a in range(-6, 4))
"""the default action set (m/s^2)"""


def _random_target_obs(rng, n):
    """``n`` random target observations (own speed, acceleration on the action grid, distance and
    time to the conflict point; the ego past, stopped, near or far; absent in a tenth)."""
    obs = np.zeros((n, O.SIZE), dtype=np.float32)
    obs[:, O.OWN_SPEED] = rng.uniform(0, 20, n)
    obs[:, O.OWN_ACCEL] = rng.choice(TARGET_ACC, n)
    obs[:, O.OWN_TO_CONFLICT] = rng.uniform(-10, 60, n)
    obs[:, O.OWN_TIME_TO_CONFLICT] = np.where(obs[:, O.OWN_TO_CONFLICT] < 0, -1, rng.uniform(0, 8, n))
    obs[:, O.OTHER_SPEED] = rng.uniform(0, 12, n)
    obs[:, O.OTHER_TIME_TO_CONFLICT] = rng.choice([-1.0, 0.3, 1.7, 4.2, 9.0], n)
    obs[:, O.OTHER_PRESENT] = rng.choice([0.0, 1.0], n, p=[0.1, 0.9])
    return obs


@pytest.fixture
def random_obs():
    """``random_obs(rng, n)``: random target observations for the learned targets' tests."""
    return _random_target_obs
