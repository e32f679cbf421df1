"""The registry of target behaviours: the names a scenario file's ``target.behavior`` may use.

The worlds keep a behaviour as an opaque name plus parameters
(:mod:`envs.scenarios`); this module turns it into a policy. The scripted
behaviours of :mod:`agents.scripted` are registered here; a user adds one
without touching any module's dict::

    from agents.registry import register_behavior
    from agents.scripted import ScriptedPolicy

    class Hesitant(ScriptedPolicy):
        name = "hesitant"
        def __init__(self, accelerations, brake_mps2=-1.0):
            super().__init__(accelerations)
            self.brake = brake_mps2
        def act(self, obs):
            return self.nearest(self.brake)

    register_behavior("hesitant", Hesitant)
    # a scenario file may now say  target = { ..., behavior = "hesitant", params = { brake_mps2 = -2.0 } }

A factory is called as ``factory(accelerations, **params)`` and returns a
policy (``reset(seed)``, ``act(obs) -> int``, :mod:`agents.policy`). Unknown
parameters must raise ``TypeError`` or ``ValueError``; :func:`check_scenarios`
turns that into a :class:`envs.scenarios.ScenarioError` naming the scenario and field.
A factory may carry ``check_params(**params)``, which :func:`check_scenarios` calls
instead of building the policy on a probe action set.

Besides the scripted behaviours, ``learned`` plays a learned target's checkpoint
(:mod:`agents.learned_target`): ``target = { ..., behavior = "learned", checkpoint = "PATH" }``.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable

from agents import learned_target, scripted
from envs.scenarios import ScenarioError

_BEHAVIORS: dict[str, Callable[..., Any]] = {}

_PROBE_ACTIONS = (-6.0, -3.0, 0.0, 3.0)
"""a small action set to build a policy on when only its parameters are checked"""


def register_behavior(name: str, factory: Callable[..., Any], *, replace: bool = False) -> None:
    """Make ``name`` usable as a scenario's ``target.behavior``.

    ``replace=True`` allows re-registering a name (otherwise a clash is an error)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"behaviour name must be an identifier, got {name!r}")
    if not callable(factory):
        raise TypeError(f"behaviour {name!r}: the factory must be callable, got {factory!r}")
    if name in _BEHAVIORS and not replace and _BEHAVIORS[name] is not factory:
        raise ValueError(f"behaviour {name!r} is already registered (pass replace=True to override)")
    _BEHAVIORS[name] = factory


def behaviors() -> tuple[str, ...]:
    """The registered behaviour names."""
    return tuple(_BEHAVIORS)


def make_target_policy(behavior: str, accelerations, **params) -> Any:
    """Build the policy of a registered behaviour. Unknown names raise ``ValueError``;
    invalid parameters raise what the factory raises (``TypeError``/``ValueError``)."""
    factory = _BEHAVIORS.get(behavior)
    if factory is None:
        raise ValueError(f"unknown target behaviour {behavior!r} (known: {', '.join(_BEHAVIORS)})")
    return factory(accelerations, **params)


def make_target(target, accelerations) -> Any:
    """The policy of a scenario's target (:class:`envs.scenarios.TargetInit`)."""
    return make_target_policy(target.behavior, accelerations, **dict(target.params))


def check_scenarios(scenarios: Iterable) -> None:
    """Check every scenario's behaviour name and parameters up front; raise
    :class:`envs.scenarios.ScenarioError` naming the scenario and the field."""
    from envs.drivers import DRIVERS
    for sc in scenarios:
        listed = getattr(sc, "vehicles", ())
        if not listed:
            _check_target(sc, sc.target, "target")
            continue
        for k, v in enumerate(listed):
            if v.role == "target":
                _check_target(sc, v, f"vehicle[{k}]")
            elif v.role == "traffic" and v.behavior not in DRIVERS:
                raise ScenarioError(f"scenario {sc.name!r}: field 'vehicle[{k}].behavior' is {v.behavior!r}, which is "
                                    f"not a traffic driver (known: {', '.join(DRIVERS)})")


def _check_target(sc, target, field: str) -> None:
    b = target.behavior
    if b not in _BEHAVIORS:
        raise ScenarioError(f"scenario {sc.name!r}: field '{field}.behavior' is {b!r}, which is not a known "
                            f"behaviour (known: {', '.join(_BEHAVIORS)})")
    check = getattr(_BEHAVIORS[b], "check_params", None)
    if check is not None:  # a factory that checks its own parameters (e.g. verifies a file)
        try:
            check(**dict(target.params))
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"scenario {sc.name!r}: behaviour {b!r}: {exc}") from None
        return
    try:
        make_target(target, _PROBE_ACTIONS)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"scenario {sc.name!r}: field '{field}.params' is invalid for behaviour "
                            f"{b!r}: {exc}") from None


for _cls in (*scripted.BEHAVIORS.values(), *scripted.LEVEL_K_BEHAVIORS.values()):
    register_behavior(_cls.name, _cls)
register_behavior("learned", learned_target.learned_behavior)
