"""Top-down rgb_array rendering (envs.render)."""

from __future__ import annotations

import numpy as np
import pytest

from envs import intersection_v0
from envs.render import _EGO, _TARGET, SIZE_PX
from envs.scenarios import EgoInit, Scenario, TargetInit

NEAR = Scenario(name="near", ego=EgoInit(15.0, 8.0), target=TargetInit(20.0, 10.0))


def has_colour(img, colour) -> int:
    return int(np.all(img == np.array(colour, dtype=np.uint8), axis=-1).sum())


def test_rgb_array_frame():
    env = intersection_v0.parallel_env(scenarios=NEAR, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.shape == (SIZE_PX, SIZE_PX, 3) == (400, 400, 3)
    # a 4.5 m x 1.8 m car at 5 px/m covers about 22 x 9 = 200 pixels
    assert 120 < has_colour(img, _EGO) < 300
    assert 120 < has_colour(img, _TARGET) < 300
    # the ego is south of the centre (lower half of the image), the target north (upper half)
    ys_e = np.nonzero(np.all(img == _EGO, axis=-1))[0]
    ys_t = np.nonzero(np.all(img == _TARGET, axis=-1))[0]
    assert ys_e.min() > SIZE_PX / 2 and ys_t.max() < SIZE_PX / 2


def test_gone_vehicle_is_not_drawn():
    env = intersection_v0.parallel_env(scenarios=NEAR, render_mode="rgb_array")
    env.reset(seed=0)
    while "ego" in env.agents:  # the ego floors it and leaves, the target waits
        env.step({a: env.accelerations(a).index(3.0 if a == "ego" else -6.0) for a in env.agents})
    img = env.render()
    assert has_colour(img, _EGO) == 0 and has_colour(img, _TARGET) > 100


def test_far_vehicles_are_off_screen():
    env = intersection_v0.parallel_env(render_mode="rgb_array")  # case_a: 40 m and 52.8 m out
    env.reset(seed=0, options={"scenario": "case_a"})
    img = env.render()
    assert has_colour(img, _EGO) < 200  # at the edge of the 40 m view at most
    assert has_colour(img, _TARGET) == 0


def test_render_without_mode_warns_and_returns_none():
    env = intersection_v0.parallel_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_render_before_reset_draws_the_empty_road():
    img = intersection_v0.parallel_env(render_mode="rgb_array").render()
    assert img.shape == (400, 400, 3) and has_colour(img, _EGO) == 0
