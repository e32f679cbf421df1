"""Payoff models (paper §II.D eq5–eq14, and the malicious payoff of §III).

A payoff model scores one vehicle's *post-decision* situation: where both
vehicles are, and how fast they move, one decision interval after a joint
action. The env uses it for each agent's reward (one joint action, Python
floats); the game of :mod:`aseq_marl.method.game` uses the very same functions on
``(n_ego, n_target)`` arrays of every joint action (numpy broadcasting). The
``ops`` argument picks the backend (:mod:`aseq_marl.model.ops`).

Every model returns :class:`PayoffParts`, the named terms reported in the
env's ``info``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Protocol

from aseq_marl.model.config import EnvConfig, MaliciousPayoffConfig, PayoffConfig
from aseq_marl.model.ops import SCALAR

_TINY = 1e-12
_EXP_MAX = 50.0  # exponents above this saturate every clipped payoff anyway


class Kin(NamedTuple):
    """Post-decision kinematics of one vehicle (floats or broadcastable arrays)."""

    x: object
    """position x (m)"""
    y: object
    """position y (m)"""
    vx: object
    """velocity x (m/s)"""
    vy: object
    """velocity y (m/s)"""
    v: object
    """speed (m/s)"""
    a: object
    """acceleration chosen for this step, a_{t+1} (m/s^2)"""
    a_prev: object
    """acceleration of the previous step, a_t (m/s^2)"""
    remaining: object
    """distance left until the vehicle has cleared the intersection box (m)"""


class PayoffParts(NamedTuple):
    """Named terms of a payoff U = W_s f_s + W_e f_e + W_c f_c (eq5)."""

    f_s: object
    f_e: object
    f_c: object
    W_s: object
    W_e: object
    W_c: object
    TTC: object
    U: object


class PayoffModel(Protocol):
    """Anything that scores a vehicle's post-decision situation."""

    name: str

    def evaluate(self, own: Kin, other: Kin, ops=SCALAR, ttc=None) -> PayoffParts:
        """``ttc``: the pair's TTC if already known (it is symmetric)."""
        ...


def time_to_collision(own: Kin, other: Kin, ops=SCALAR):
    """TTC (eq8, sign corrected as SPEC §2 says), in s.

    ``TTC = -(r . v_rel) / |v_rel|^2`` while the vehicles close in
    (``r . v_rel < 0``), else ``+inf``; ``|v_rel| ~ 0`` also gives ``+inf``.
    Symmetric in the two vehicles. Never NaN.
    """
    rx, ry = other.x - own.x, other.y - own.y
    wx, wy = other.vx - own.vx, other.vy - own.vy
    dot = rx * wx + ry * wy
    vv = wx * wx + wy * wy
    closing = (dot < 0.0) & (vv > _TINY)
    return ops.where(closing, -dot / ops.maximum(vv, _TINY), ops.inf)


def distance_to_centre(k: Kin, ops=SCALAR):
    """Euclidean distance to the intersection centre (0, 0) (eq7), in m."""
    return ops.sqrt(k.x * k.x + k.y * k.y)


def adaptive_safety_weight(ttc, ttc_crit: float, k: float, ops=SCALAR):
    """W_s(TTC) (eq13): 1/3 above ``ttc_crit``, rising toward 1 as TTC -> 0."""
    ratio = ttc_crit / ops.maximum(ttc, _TINY)
    rising = 1.0 / 3.0 + (2.0 / 3.0) * (1.0 - ops.exp(-k * ratio))
    return ops.where(ttc <= ttc_crit, rising, 1.0 / 3.0)


def _weights(adaptive: bool, fixed: tuple, ttc, ttc_crit: float, k: float, ops):
    if not adaptive:
        return fixed
    w_s = adaptive_safety_weight(ttc, ttc_crit, k, ops)
    w_o = (1.0 - w_s) / 2.0  # eq14
    return w_s, w_o, w_o


class StandardPayoff:
    """The paper's payoff U (eq5–eq14).

    Parameters
    ----------
    cfg : the constants (units in :class:`aseq_marl.model.config.PayoffConfig`)
    speed_limit_mps : legal limit v_max, which sets t_min in eq10
    a_min, a_max : the vehicle's acceleration range (m/s^2), normalising eq12
    """

    name = "standard"

    def __init__(self, cfg: PayoffConfig, speed_limit_mps: float, a_min: float, a_max: float):
        self.cfg = cfg
        self.v_max = speed_limit_mps
        self.a_span = a_max - a_min

    def safety(self, own: Kin, ttc, ops=SCALAR):
        """f_s (eq9): E(t+1) (eq6) at or below the threshold speed, else
        ``1 - exp(-k1 (TTC - TTC_min))`` clipped to [-1, 1]."""
        c = self.cfg
        e_next = ops.exp(-c.beta * distance_to_centre(own, ops))
        moving = 1.0 - ops.exp(ops.minimum(-c.k1 * (ttc - c.ttc_min_s), _EXP_MAX))
        return ops.where(own.v <= c.v_threshold_mps, e_next, ops.clip(moving, -1.0, 1.0))

    def efficiency(self, own: Kin, ops=SCALAR):
        """f_e (eq10): ``exp(-k2 (t - t_min) / t_min)`` with t the time to clear
        the intersection at the post-decision speed and t_min the same at v_max;
        ``(t - t_min)/t_min = v_max/v - 1``. 1 once the vehicle has cleared it."""
        lag = self.v_max / ops.maximum(own.v, _TINY) - 1.0
        return ops.where(own.remaining <= 0.0, 1.0,
                         ops.exp(ops.minimum(-self.cfg.k2 * lag, _EXP_MAX)))

    def comfort(self, own: Kin, ops=SCALAR):
        """f_c (eq12): ``1 - k3 |a_{t+1} - a_t| / (a_max - a_min)``."""
        return 1.0 - self.cfg.k3 * ops.abs(own.a - own.a_prev) / self.a_span

    def evaluate(self, own: Kin, other: Kin, ops=SCALAR, ttc=None) -> PayoffParts:
        c = self.cfg
        if ttc is None:
            ttc = time_to_collision(own, other, ops)
        f_s, f_e, f_c = self.safety(own, ttc, ops), self.efficiency(own, ops), self.comfort(own, ops)
        w_s, w_e, w_c = _weights(c.adaptive_weights is not False, c.fixed_weights, ttc, c.ttc_crit_s, c.k_ws, ops)
        return PayoffParts(f_s, f_e, f_c, w_s, w_e, w_c, ttc, w_s * f_s + w_e * f_e + w_c * f_c)


class MaliciousPayoff:
    """The malicious target's altered payoff (paper §III).

    ``f_s = exp(-d/D) (1 - exp(-TTC/T))`` with d the distance to the other
    vehicle — it is *rewarded* for getting close while the TTC is not yet
    small; ``f_e = v / v_max`` (rewards speeding); ``f_c = 0``.
    """

    name = "malicious"

    def __init__(self, cfg: MaliciousPayoffConfig, speed_limit_mps: float):
        self.cfg = cfg
        self.v_max = speed_limit_mps

    def evaluate(self, own: Kin, other: Kin, ops=SCALAR, ttc=None) -> PayoffParts:
        c = self.cfg
        if ttc is None:
            ttc = time_to_collision(own, other, ops)
        dx, dy = other.x - own.x, other.y - own.y
        d = ops.sqrt(dx * dx + dy * dy)
        f_s = ops.exp(-d / c.distance_decay_m) * (1.0 - ops.exp(-ttc / c.ttc_decay_s))
        f_e = own.v / self.v_max
        f_c = 0.0 * own.v
        w_s, w_e, w_c = _weights(c.adaptive_weights, c.fixed_weights, ttc, c.ttc_crit_s, c.k_ws, ops)
        return PayoffParts(f_s, f_e, f_c, w_s, w_e, w_c, ttc, w_s * f_s + w_e * f_e + w_c * f_c)


PayoffFactory = Callable[[EnvConfig, str], PayoffModel]
"""``factory(env_config, agent) -> PayoffModel``"""

_PAYOFFS: dict[str, PayoffFactory] = {}


def register_payoff(name: str, factory: PayoffFactory, *, replace: bool = False) -> None:
    """Make ``name`` usable as ``EnvConfig.ego_payoff`` / ``target_payoff``.

    ``factory(env_config, agent)`` returns an object with ``name`` and
    ``evaluate(own, other, ops=SCALAR, ttc=None) -> PayoffParts`` (:class:`PayoffModel`);
    written with :mod:`aseq_marl.model.ops` it runs on floats and on the arrays
    of the game's look-ahead alike. Example: README, "Write a payoff"."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"payoff name must be an identifier, got {name!r}")
    if name in _PAYOFFS and not replace and _PAYOFFS[name] is not factory:
        raise ValueError(f"payoff model {name!r} is already registered (pass replace=True to override)")
    _PAYOFFS[name] = factory


def payoff_models() -> tuple[str, ...]:
    """The registered payoff model names."""
    return tuple(_PAYOFFS)


def make_payoff(name: str, cfg: EnvConfig, agent: str) -> PayoffModel:
    """Build the registered payoff model ``name`` for ``agent``."""
    factory = _PAYOFFS.get(name)
    if factory is None:
        raise ValueError(f"unknown payoff model {name!r} for {agent} (known: {', '.join(_PAYOFFS)})")
    return factory(cfg, agent)


def _standard(cfg: EnvConfig, agent: str) -> StandardPayoff:
    acc = getattr(cfg.world, agent).actions.accelerations
    return StandardPayoff(cfg.standard, cfg.world.speed_limit_mps, acc[0], acc[-1])


register_payoff("standard", _standard)
register_payoff("malicious", lambda cfg, agent: MaliciousPayoff(cfg.malicious, cfg.world.speed_limit_mps))
