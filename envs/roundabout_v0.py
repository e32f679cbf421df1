"""Versioned entry point of the roundabout env (PettingZoo convention).

``parallel_env(**kwargs)`` builds :class:`envs.roundabout.RoundaboutEnv`;
``env(**kwargs)`` the AEC version through PettingZoo's conversion;
``raw_env`` is the unwrapped AEC class. Documentation: :mod:`envs.roundabout`.
"""

from pettingzoo.utils import parallel_to_aec, wrappers

from envs.roundabout import RoundaboutEnv, __doc__  # noqa: F401


def parallel_env(**kwargs) -> RoundaboutEnv:
    """The parallel env (the primary API)."""
    return RoundaboutEnv(**kwargs)


def raw_env(**kwargs):
    """The AEC env without the order-enforcing wrapper."""
    return parallel_to_aec(RoundaboutEnv(**kwargs))


def env(**kwargs):
    """The AEC env, wrapped like PettingZoo's own envs."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))
