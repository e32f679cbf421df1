"""
# Roundabout

| | |
|---|---|
| Import | `from envs import roundabout_v0` |
| Actions | Discrete |
| Parallel API | Yes |
| Manual control | No |
| Agents | `agents = ["ego", "target"]` |
| Agents count | 2 |
| Action shape | () |
| Action values | ego Discrete(19): -6, -5.5, ..., +3 m/s^2; target Discrete(10): -6, -5, ..., +3 m/s^2 |
| Observation shape | (20,) |
| Observation values | float32, see :mod:`envs.observation` |

The second world of the paper (§IV, "Generalization test"): a single-lane
roundabout with four arms, counter-clockwise circulation (right-hand traffic),
ring centre line radius 13 m (`world.ring_radius_m`), lane width 3.5 m, entry
and exit curves of radius 12 m (`world.ring_entry_radius_m`) joining the arms
tangentially. The **ego** enters from the south and leaves at the opposite
(north) exit; the **target** enters from the north, circulates through the
west and south side of the ring, passes the ego's entry and leaves at the east
exit. The conflict point is where the ego's entry joins the ring (the paths
merge there and share the ring up to the east exit); it is computed from the
path geometry. Layout details: :class:`envs.world.RoundaboutWorld`.

Everything else is the intersection's (:mod:`envs.intersection`, whose
docstring documents the spaces, rewards, info, episode end and the torchrl
usage): the same vehicle model, payoff models, observation layout, scenarios
(distances and times to the conflict point mean the same here), scripted
targets, ToM, oracle and agents. The "intersection box" of the payoffs and of
the episode end is the disc of the ring's outer edge (radius 14.75 m): a vehicle
has cleared the roundabout, and its episode ends, once its rear has left that
disc on its exit.

### Arguments

``` python
roundabout_v0.parallel_env(scenarios=None, config=None, render_mode=None, payoffs=None)
```

As :mod:`envs.intersection`; `config.world.layout` is set to `"roundabout"`
whatever it says (an `EnvConfig` with `world.layout = "roundabout"` given to the
intersection env's constructor builds the same env).

### Example

>>> from envs import roundabout_v0
>>> env = roundabout_v0.parallel_env()
>>> obs, infos = env.reset(seed=123)
>>> env.metadata["name"]
'roundabout_v0'
>>> round(float(obs["ego"][6]), 1)  # case A: the ego starts 40 m before the conflict point
40.0

### Version History

* v0: first release.
"""

from __future__ import annotations

from typing import Mapping

from aseq_marl.model.config import EnvConfig
from envs.intersection import IntersectionEnv


def roundabout_config(config: EnvConfig | Mapping | None = None) -> EnvConfig:
    """``config`` (an :class:`EnvConfig`, a dict of its fields, or None) with ``world.layout = "roundabout"``."""
    if isinstance(config, Mapping):
        config = EnvConfig.from_dict(config)
    config = config or EnvConfig()
    return config.replace(world=config.world.replace(layout="roundabout"))


class RoundaboutEnv(IntersectionEnv):
    """The roundabout as a PettingZoo parallel env (this module's docstring is its documentation)."""

    metadata = {**IntersectionEnv.metadata, "name": "roundabout_v0"}

    def __init__(self, scenarios=None, config: EnvConfig | Mapping | None = None, render_mode: str | None = None,
                 payoffs=None):
        super().__init__(scenarios=scenarios, config=roundabout_config(config), render_mode=render_mode,
                         payoffs=payoffs)
