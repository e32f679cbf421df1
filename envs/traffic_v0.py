"""Versioned entry point of the traffic env (PettingZoo convention).

``parallel_env(**kwargs)`` builds :class:`envs.traffic.TrafficEnv`;
``env(**kwargs)`` the AEC version through PettingZoo's conversion;
``raw_env`` is the unwrapped AEC class. Documentation: :mod:`envs.traffic`.
"""

from pettingzoo.utils import parallel_to_aec, wrappers

from envs.traffic import TrafficEnv, __doc__  # noqa: F401


def parallel_env(**kwargs) -> TrafficEnv:
    """The parallel env (the primary API)."""
    return TrafficEnv(**kwargs)


def raw_env(**kwargs):
    """The AEC env without the order-enforcing wrapper."""
    return parallel_to_aec(TrafficEnv(**kwargs))


def env(**kwargs):
    """The AEC env, wrapped like PettingZoo's own envs."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))
