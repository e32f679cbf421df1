"""An oracle reference ego (beyond the paper).

It knows the target's behaviour exactly — it simulates the target's policy
forward, reacting to the oracle's own moves — and searches for the
**fastest collision-free crossing** under exactly the ego's limits (its
action set and speed cap, the same kinematics and swept collision test as
the env). It is the limit against which decision quality is judged: an
agent's crossing time divided by the oracle's is its efficiency ratio.

The target
----------
``target_policy`` is the object that will drive the target — a scripted
behaviour (:mod:`agents.scripted`) or a learned policy. Without one the
oracle builds the scenario's target through the behaviour registry
(:func:`agents.registry.make_target`: a scripted behaviour, or a learned
checkpoint named in a scenario file), the same one
:func:`aseq_marl.episode.run_episode` builds. The policy must be
deterministic given its observation and must not keep state between calls
(the search asks it about many hypothetical states in any order), so
:class:`agents.scripted.RandomPolicy` is refused. A policy with
``act_batch(obs (N, 20)) -> (N,)`` is asked about a whole search layer at
once; any other is asked row by row through ``act``.

Search (both methods)
---------------------
Breadth-first over decision steps: a layer holds the joint states
(ego, target) reachable after ``k`` steps without collision. Dominance
pruning: among nodes with the same ego speed and the same target state
(arc length to 1 mm, speed to 1e-6 m/s), only the one furthest along the
ego's path is kept, and at most ``beam`` nodes (furthest first) survive
each step. This is dynamic programming over (time, ego speed, target
state) with the value "furthest ego arc length". The first step at which
any node clears the intersection gives the crossing time.

What is exact: every node is simulated exactly (the env's kinematics, the
target's own policy on the observation the env would give it, the env's
swept collision test), so every plan found is collision-free in the env and
its crossing time is real. Against a target that ignores the ego (malicious)
the target state is the same for every node, a layer holds at most one node
per reachable ego speed, the beam never binds, and the answer is the optimum
over the action grid as far as the dominance rule holds ("further at the same
speed is never worse" — true for reaching the box first; it can fail when
waiting behind the target would be the only safe move, which the search then
misses). Against reactive targets the target state varies with the ego's
history, layers hit ``beam`` and the result is the best within the beam.

Methods
-------
``"dp"`` (default) expands a whole layer at once in numpy — the target's
observations (:func:`envs.planning.observe`), its actions (``act_batch``), the
kinematics and the swept collision test (:func:`envs.planning.swept_collision`) —
and applies the same dominance, tie-breaking and beam as ``"beam"``, the
original node-by-node search (kept as the reference for the equivalence
tests). Both give the same plans (equal on all 55 scenarios of
``aseq bench oracle_methods``; the speed-ups are in docs/benchmarks.md).
Against a target that ignores the ego (its policy's ``ignores_other``:
malicious, deceptive, the constant ones) the target's state is the same
beside every node, so it is stepped once per layer, by the reference's own
scalar calls, and the dominance key has one target group. Layers are then
small and the fixed cost per numpy call dominates; the swept test therefore
hands its last few undecided elements to the world's scalar conservative
advancement (:mod:`envs.planning`), which continues them from where the array
loop stopped.

``"suite"`` runs the suite search of :mod:`agents.oracle_suite` on the env's
one state: :func:`agents.oracle_suite.plan_suite` plans many scenarios at
once (one layer holds the nodes of every scenario still searching), with the
same plans as ``"dp"`` scenario by scenario. :class:`OraclePolicy` plans a
suite that way, ``batch`` scenarios at a time, and evaluation's oracle pass
(:func:`aseq_marl.experiments.run_suite`) goes through it. ``"dp"`` stays the
per-scenario search the suite search is tested against.

Comfort: ``max_jerk_mps3`` bounds the change of acceleration between steps
(issue 11); an ego with a jerk-limited actuator (``world.ego.jerk_limit_mps3``)
is planned under that limit (the tighter of the two when both are given), so
the oracle drives the same vehicle as the agents it is compared with. On a 1 m/s^2 action grid (the paper's) with dt = 0.1 s any bound in
[10, 20) m/s^3 allows changes of one grid step per decision (on the ego's default 0.5 m/s^2
grid, [5, 10) does); the RMS jerk of a
plan is then ``10 m/s^3 x sqrt(fraction of steps that change)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.registry import make_target
from agents.scripted import RandomPolicy

METHODS = ("dp", "beam", "suite")
"""Search implementations of :func:`plan_crossing` (``"suite"``: :mod:`agents.oracle_suite` on one scenario)."""
DEFAULT_BEAM = 10_000
"""nodes kept per step by default. On the ego's 0.5 m/s^2 grid with the jerk limit a layer holds
a node per (speed, acceleration) even against a malicious target, several thousand after a few
seconds; a beam of 2,000 (enough on the 1 m/s^2 grid) then dropped the slow, yielding plans
and found no crossing in 17 of 60 random malicious scenarios (``random:60:2024``) and 7 of 40
aggressive ones, where 10,000 and 50,000 find one in every scenario, at equal times for all 60
malicious and 39 of the 40 aggressive (one 0.4 s later). 10,000 cost about 0.3 s per malicious
and 0.5 s per aggressive scenario with the suite search there (plan_suite on those suites, the
2-core machine with other jobs running; not yet in aseq bench's figures)"""


@dataclass
class Plan:
    """The oracle's answer for one scenario."""

    actions: list[int]
    """ego action index per step until it clears"""
    crossing_time_s: float | None
    """None when no collision-free crossing exists within the time limit"""
    expanded: int
    """search nodes expanded"""


def plan_crossing(env, target_policy=None, beam: int = DEFAULT_BEAM, method: str = "dp",
                  max_jerk_mps3: float | None = None) -> Plan:
    """Plan from ``env``'s current state (call right after ``env.reset``).

    Parameters
    ----------
    env : the intersection env (a wrapper is unwrapped: the oracle plans from the true state)
    target_policy : the target's actual policy; None builds the scenario's scripted
        behaviour. Deterministic and stateless given the observation (not
        :class:`agents.scripted.RandomPolicy`)
    beam : nodes kept per step (the furthest along the ego's path)
    method : ``"dp"`` (vectorised layers, default), ``"beam"`` (node by node, the reference) or
        ``"suite"`` (the suite search of :mod:`agents.oracle_suite` on this one state; the same plan)
    max_jerk_mps3 : comfort bound (m/s^3, None: none): from one step to the next the
        ego's acceleration may change by at most ``max_jerk_mps3 * dt`` (the first step
        is measured from the scenario's ``ego.accel_mps2``), so the plan's RMS jerk is at
        most this. The last acceleration then joins the dominance key.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    check_search_args(beam, max_jerk_mps3)
    env = getattr(env, "unwrapped", env)
    max_jerk_mps3 = jerk_bound(env, max_jerk_mps3)
    tpol = target_for(env, env.scenario, target_policy)
    if method == "suite":
        from agents.oracle_suite import search
        return search(env, [(env.vehicles["ego"], env.vehicles["target"], env.scenario.duration_s, tpol)],
                      beam, max_jerk_mps3)[0]
    return (_plan_layers if method == "dp" else _plan_beam)(env, tpol, beam, max_jerk_mps3)


def check_search_args(beam, max_jerk_mps3) -> None:
    """ValueError naming the argument unless ``beam`` is an integer >= 1 and
    ``max_jerk_mps3`` is None or > 0 (shared by :func:`plan_crossing` and
    :func:`agents.oracle_suite.plan_suite`)."""
    if not (isinstance(beam, int) and beam >= 1):
        raise ValueError(f"beam must be an integer >= 1, got {beam!r}")
    if max_jerk_mps3 is not None and not max_jerk_mps3 > 0:
        raise ValueError(f"max_jerk_mps3 must be > 0 m/s^3 or None, got {max_jerk_mps3!r}")


def jerk_bound(env, max_jerk_mps3: float | None) -> float | None:
    """The jerk bound the plan obeys: the ego's actuator limit (``world.ego.jerk_limit_mps3``)
    and any tighter ``max_jerk_mps3`` asked for (m/s^3; None: none)."""
    limit = env.world.vehicles["ego"].jerk_limit_mps3
    if limit is not None:
        return limit if max_jerk_mps3 is None else min(max_jerk_mps3, limit)
    return max_jerk_mps3


def target_for(env, scenario, target_policy=None, cache: dict | None = None):
    """The policy the oracle plans against in ``scenario``: ``target_policy``, or the
    scenario's own behaviour built through the registry (with ``cache``, one object per
    distinct behaviour and parameters). ValueError for :class:`agents.scripted.RandomPolicy`."""
    tpol = target_policy
    if tpol is None:
        key = None
        if cache is not None:
            try:
                key = (scenario.target.behavior, frozenset(dict(scenario.target.params).items()))
                hash(key)
            except TypeError:  # unhashable parameters: built for this scenario alone
                key = None
        tpol = cache.get(key) if key is not None else None
        if tpol is None:
            tpol = make_target(scenario.target, env.accelerations("target"))
            if key is not None:
                cache[key] = tpol
    if isinstance(tpol, RandomPolicy):
        raise ValueError("the oracle needs a deterministic target policy, not 'random'")
    return tpol


def _plan_beam(env, tpol, beam: int, max_jerk_mps3: float | None = None) -> Plan:
    """The reference search, one node and one action at a time (scalar world calls)."""
    sc = env.scenario
    world = env.world
    acc_e = env.accelerations("ego")
    acc_t = env.accelerations("target")
    dt = world.cfg.dt_s
    s_clear_e, s_clear_t = world.s_clear["ego"], world.s_clear["target"]
    max_steps = int(round(sc.duration_s / dt))
    da_max = None if max_jerk_mps3 is None else max_jerk_mps3 * dt + 1e-9
    # node: (ego state, target state, parent index, action)
    layers: list[list[tuple]] = [[(env.vehicles["ego"], env.vehicles["target"], -1, -1)]]
    expanded = 0
    for step in range(max_steps):
        best: dict[tuple, tuple] = {}
        done_node = None
        for k, (e, t, _, _) in enumerate(layers[-1]):
            t_gone = t.s >= s_clear_t
            if t_gone:
                j, t2 = None, t
            else:
                j = int(tpol.act(env.observe("target", {"ego": e, "target": t})))
                t2 = world.advance("target", t, acc_t[j])
            for i in range(len(acc_e) - 1, -1, -1):
                expanded += 1
                if da_max is not None and abs(acc_e[i] - e.a) > da_max:
                    continue
                if not t_gone and world.swept_collision(e, t, acc_e[i], acc_t[j]):
                    continue
                e2 = world.advance("ego", e, acc_e[i])
                node = (e2, t2, k, i)
                if e2.s >= s_clear_e:
                    if done_node is None or e2.s > done_node[0].s:
                        done_node = node
                    continue
                key = (round(e2.v, 6), round(t2.s, 3), round(t2.v, 6))
                if da_max is not None:  # the acceleration it goes on from (settled: envs.world.World.advance)
                    key += (round(e2.a, 6),)
                if key not in best or e2.s > best[key][0].s:
                    best[key] = node
        if done_node is not None:
            layers.append([done_node])
            return Plan(_backtrack(layers), round((step + 1) * dt, 9), expanded)
        nxt = sorted(best.values(), key=lambda n: -n[0].s)[:beam]
        if not nxt:
            return Plan([], None, expanded)
        layers.append(nxt)
    return Plan([], None, expanded)


def _plan_layers(env, tpol, beam: int, max_jerk_mps3: float | None = None) -> Plan:
    """The same search as :func:`_plan_beam`, one whole layer per numpy call.

    Children are laid out in the reference's iteration order (node by node,
    the ego's actions from the strongest acceleration down), so that its
    tie-breaks are kept: among equal keys the first furthest node wins, the
    survivors are ordered by arc length, then by where their key first
    appeared, and the done node is the first furthest.
    """
    from aseq_marl.model.ops import ARRAY
    from envs import planning
    from envs.kinematics import VehicleState, advance
    world = env.world
    cfg = world.cfg
    acc_e = np.asarray(env.accelerations("ego"), dtype=float)
    acc_t = np.asarray(env.accelerations("target"), dtype=float)
    n_e = len(acc_e)
    order_e = np.arange(n_e - 1, -1, -1)  # strongest acceleration first, as the reference
    a_order = acc_e[order_e]
    dt = cfg.dt_s
    a_dt = (a_order * dt)[None, :]  # the same products, in the same order, as envs.kinematics.advance
    half_a_dt2 = (0.5 * a_order * dt * dt)[None, :]
    cap_e, cap_t = world.vehicles["ego"].max_speed_mps, world.vehicles["target"].max_speed_mps
    s_clear_e, s_clear_t = world.s_clear["ego"], world.s_clear["target"]
    max_steps = int(round(env.scenario.duration_s / dt))
    act_batch = getattr(tpol, "act_batch", None)
    # a target that ignores the ego (``ignores_other``) moves the same way under every ego plan:
    # all nodes of a layer then share one target state, kept once (arrays of size 1)
    shared = bool(getattr(tpol, "ignores_other", False))
    e0, t0 = env.vehicles["ego"], env.vehicles["target"]
    es, ev, ea = (np.array([x], dtype=float) for x in (e0.s, e0.v, e0.a))
    ts, tv, ta = (np.array([x], dtype=float) for x in (t0.s, t0.v, t0.a))
    parents: list[tuple[np.ndarray, np.ndarray]] = []  # per layer: (parent index, action index)
    expanded = 0
    for step in range(max_steps):
        n = es.size
        expanded += n * n_e
        here = ts < s_clear_t  # the target is still in play (once it has cleared it is frozen and harmless)
        all_here = bool(here.all())
        if all_here or here.any():
            sub = slice(None) if all_here else here
            if shared:  # one target state (all_here): its move beside any node, by the scalar calls of the reference
                e, t = (VehicleState(float(x[0]), float(y[0]), float(z[0])) for x, y, z in ((es, ev, ea), (ts, tv, ta)))
                j = int(tpol.act(env.observe("target", {"ego": e, "target": t})))
                t2 = world.advance("target", t, float(acc_t[j]))
                a_here, v_t = np.array([t2.a]), np.array([t2.v])
            else:
                obs = planning.observe(env, "target", {"ego": es[sub], "target": ts[sub]},
                                    {"ego": ev[sub], "target": tv[sub]}, {"ego": ea[sub], "target": ta[sub]})
                j = (np.asarray(act_batch(obs), dtype=np.int64) if act_batch is not None
                     else np.fromiter((int(tpol.act(o)) for o in obs), dtype=np.int64, count=len(obs)))
                a_here = acc_t[j]
                ds_t, v_t = advance(tv[sub], a_here, dt, cap_t, ARRAY)
            # children, shape (n, n_e), in the reference's iteration order
            hit_here = planning.swept_collision(world, es[sub, None], ev[sub, None], ts[sub, None], tv[sub, None],
                                             a_order[None, :], a_here[:, None])
            if shared:
                ts2, tv2, ta2 = np.array([t2.s]), v_t, a_here
                hit = np.broadcast_to(hit_here, (n, n_e))
            elif all_here:
                ts2, tv2, ta2, hit = ts + ds_t, v_t, a_here, hit_here
            else:
                ts2, tv2, ta2 = ts.copy(), tv.copy(), ta.copy()
                ts2[here], tv2[here], ta2[here] = ts[here] + ds_t, v_t, a_here
                hit = np.zeros((n, n_e), dtype=bool)
                hit[here] = hit_here
        else:
            ts2, tv2, ta2 = ts, tv, ta
            hit = np.zeros((n, n_e), dtype=bool)
        # the ego's kinematics for every (node, action): envs.kinematics.advance on arrays
        v_e = ev[:, None] + a_dt
        s_e = es[:, None] + (ev[:, None] * dt + half_a_dt2)
        if (v_e < 0.0).any() or (v_e > cap_e).any():
            ds_e, v_e = advance(ev[:, None], a_order[None, :], dt, cap_e, ARRAY)
            s_e = es[:, None] + ds_e
        ok = ~hit
        if max_jerk_mps3 is not None:
            ok &= np.abs(a_order[None, :] - ea[:, None]) <= max_jerk_mps3 * dt + 1e-9
        done = ok & (s_e >= s_clear_e)
        if done.any():
            flat = np.where(done, s_e, -np.inf).ravel()
            f = int(np.argmax(flat))  # the first furthest, as the reference's strict '>'
            parents.append((np.array([f // n_e]), np.array([int(order_e[f % n_e])])))
            return Plan(_backtrack_layers(parents), round((step + 1) * dt, 9), expanded)
        keep = ok & ~done
        if not keep.any():
            return Plan([], None, expanded)
        flat = np.flatnonzero(keep)  # row-major: the reference's order
        k_par = flat // n_e
        k_col = flat - k_par * n_e
        cs, cv = s_e.ravel()[flat], v_e.ravel()[flat]
        ca = world.settled("ego", cv, a_order[k_col])  # the acceleration each child goes on from
        sel = _survivors(cs, cv, k_par, ts2, tv2, beam,
                         None if max_jerk_mps3 is None else np.searchsorted(acc_e, ca - 1e-9))
        p, c = k_par[sel], k_col[sel]
        parents.append((p, order_e[c]))
        es, ev, ea = cs[sel], cv[sel], ca[sel]
        ts, tv, ta = (ts2, tv2, ta2) if shared else (ts2[p], tv2[p], ta2[p])
    return Plan([], None, expanded)


def _survivors(cs, cv, k_par, ts2, tv2, beam: int, extra=None) -> np.ndarray:
    """Indices into the candidates ``cs, cv`` (ego arc length and speed, in the
    reference's order; ``k_par`` their parent) that survive into the next layer,
    in the reference's order.

    Per key (ego speed to 1e-6 m/s, the parent's next target state: arc length
    to 1 mm, speed to 1e-6 m/s) the furthest candidate survives, the first among
    equals; survivors are ranked by arc length (descending), ties by where their
    key first appeared, and the first ``beam`` are kept. Sorting is done on
    packed integer keys (a value sort of int64 is several times faster than an
    argsort of several arrays).
    """
    vq = np.rint(cv * 1e6).astype(np.int64)
    vbits = max(int(vq.max()).bit_length(), 1)
    ibits = max(int(cs.size).bit_length(), 1)
    if ts2.size == 1:
        # one target state (a target that ignores the ego, or a single parent): one group for all
        key, gbits = vq, 1
    else:
        tq = np.rint(ts2 * 1e3).astype(np.int64)
        tvq = np.rint(tv2 * 1e6).astype(np.int64)
        tbits = max(int(tvq.max()).bit_length(), 1)
        _, gid = np.unique((tq << tbits) | tvq, return_inverse=True)
        gbits = max(int(gid.max()).bit_length(), 1)
        if tq.min() < 0 or tq.max() >= 2 ** (63 - tbits) or gbits + vbits + ibits > 62:  # pragma: no cover
            raise OverflowError("oracle search keys do not fit in 63 bits; lower beam")
        key = (gid.reshape(-1)[k_par].astype(np.int64) << vbits) | vq
    if extra is not None:  # a further small non-negative integer joins the key (the action under a jerk bound)
        ebits = max(int(extra.max()).bit_length(), 1)
        key = (key << ebits) | extra.astype(np.int64)
        gbits += ebits
    if gbits + vbits + ibits > 62:  # pragma: no cover
        raise OverflowError("oracle search keys do not fit in 63 bits; lower beam")
    win, first = first_furthest(key, cs, ibits)
    s_win = cs[win]
    if win.size > beam:
        thr = -np.partition(-s_win, beam - 1)[beam - 1]
        above = np.flatnonzero(s_win > thr)
        at = np.flatnonzero(s_win == thr)
        at = at[np.argsort(first[at], kind="stable")][:beam - above.size]
        pick = np.concatenate([above, at])
    else:
        pick = np.arange(win.size)
    order = np.argsort(-s_win[pick])
    sp = s_win[pick][order]
    if sp.size > 1 and np.any(sp[1:] == sp[:-1]):  # ties in arc length: order them by first appearance
        order = np.lexsort((first[pick], -s_win[pick]))
    return win[pick[order]]


def first_furthest(key: np.ndarray, cs: np.ndarray, ibits: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Per distinct ``key`` (ascending): the index of its furthest candidate (largest ``cs``,
    the first among equals) and the index where the key first appeared (the reference's dict
    order). ``ibits``: bits of a candidate index, when ``key << ibits`` fits in 63 bits — a
    value sort of packed (key, index) is several times faster than an argsort; None: a stable
    argsort, the same order.

    Within a key the candidates are sorted by index, and a search's candidates come parent by
    parent, the furthest parents first, so a key's first candidate is nearly always its
    furthest: only the keys whose arc lengths rise somewhere along their run are searched for
    their maximum (:func:`_run_furthest`), the others' winner is their first candidate."""
    m = cs.size
    if ibits is not None:
        packed = key << ibits
        packed |= np.arange(m, dtype=np.int64)
        packed.sort()
        idx = packed & ((1 << ibits) - 1)
        ks = packed >> ibits
    else:
        idx = np.argsort(key, kind="stable")
        ks = key[idx]
    new_key = np.empty(m, dtype=bool)
    new_key[0] = True
    np.not_equal(ks[1:], ks[:-1], out=new_key[1:])
    starts = np.flatnonzero(new_key)
    s_sorted = cs[idx]
    first = idx[starts]
    rise = s_sorted[1:] > s_sorted[:-1]
    rise &= ~new_key[1:]
    up = np.flatnonzero(rise)
    if not up.size:
        return first, first
    runs = np.unique(np.searchsorted(starts, up, side="right") - 1)  # the keys whose run rises (each rise's run)
    win = first.copy()
    win[runs] = idx[_run_furthest(s_sorted, starts, runs, m)]
    return win, first


def _run_furthest(s: np.ndarray, starts: np.ndarray, runs: np.ndarray, m: int) -> np.ndarray:
    """For the runs ``runs`` of ``s`` (run ``r`` is ``s[starts[r]:starts[r + 1]]``, the last
    ends at ``m``): the position of each one's largest element, the first among equals."""
    ends = np.append(starts[1:], m)[runs]
    lo = starts[runs]
    n = ends - lo
    sub_starts = np.cumsum(n) - n
    pos = np.arange(int(n.sum())) + np.repeat(lo - sub_starts, n)  # the runs' positions, run by run
    sub = s[pos]
    best = np.maximum.reduceat(sub, sub_starts)
    top = np.flatnonzero(sub == np.repeat(best, n))
    return pos[top[np.searchsorted(top, sub_starts)]]


def _backtrack_layers(parents) -> list[int]:
    actions = []
    k = 0
    for par, act in reversed(parents):
        actions.append(int(act[k]))
        k = int(par[k])
    return actions[::-1]


def _backtrack(layers) -> list[int]:
    actions = []
    k = 0
    for depth in range(len(layers) - 1, 0, -1):
        _, _, parent, a = layers[depth][k]
        actions.append(a)
        k = parent
    return actions[::-1]


class OraclePolicy:
    """Replays the oracle's plan open-loop (the world is deterministic).

    Bound to an env; plans on the first ``act`` of each episode from the env's
    true state (a fault wrapper around ``env`` is looked through: the oracle
    never sees noisy or late observations, and does not know of a delay in its
    own actions). When no collision-free crossing exists it brakes (index 0).

    With ``method="dp"`` and ``batch > 1``, an episode that starts from one of
    ``env.scenarios``' initial states takes its plan from a suite search
    (:func:`agents.oracle_suite.plan_suite`, the same plans). When the episodes
    follow the suite's order (the first scenario, or the one after the last),
    an episode without a plan yet plans the next ``batch`` scenarios of
    ``env.scenarios`` not planned yet, so a pass over a suite plans ``batch``
    scenarios at a time; an episode out of order (a scenario drawn at random)
    plans its own only. Any other start (a scenario passed in ``options``, a
    state set by hand) is planned by :func:`plan_crossing`, as before.

    Parameters
    ----------
    env : the env the episode runs in
    beam, method, max_jerk_mps3 : see :func:`plan_crossing`
    target_policy : the policy that drives the target; None: the scenario's scripted behaviour
    batch : scenarios planned together (1: each alone, by :func:`plan_crossing`)
    """

    name = "oracle"

    def __init__(self, env, beam: int = DEFAULT_BEAM, target_policy=None, method: str = "dp",
                 max_jerk_mps3: float | None = None, batch: int = 16):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if not (isinstance(batch, int) and batch >= 1):
            raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
        self.env, self.beam, self.method = env, beam, method
        self.target_policy = target_policy
        self.max_jerk_mps3 = max_jerk_mps3
        self.batch = batch
        self.plan: Plan | None = None
        self._k = 0
        self._plans: dict[int, Plan] = {}  # suite plans by scenario index, until their episode uses them
        self._last: int | None = None  # the scenario index of the last episode planned from the suite

    def reset(self, seed=None):
        self.plan, self._k = None, 0

    def _suite_plan(self) -> Plan | None:
        """The plan of the current episode from the suite search, or None when it does not
        start from its scenario's initial state (then it is planned alone)."""
        env = getattr(self.env, "unwrapped", self.env)
        i = env.scenario_index
        if i < 0 or env.time_s != 0.0 or env.vehicles != env.initial_states(env.scenario):
            return None
        if i not in self._plans:
            from agents.oracle_suite import plan_suite
            # a pass in suite order plans ahead; episodes drawn out of order (training) plan their own only
            ahead = self.batch if i == 0 or (self._last is not None and i == self._last + 1) else 1
            todo = [k for k in range(i, len(env.scenarios)) if k not in self._plans][:ahead]
            plans = plan_suite(env, [env.scenarios[k] for k in todo], [self.target_policy] * len(todo),
                               beam=self.beam, max_jerk_mps3=self.max_jerk_mps3, chunk=self.batch)
            self._plans.update(zip(todo, plans))
        self._last = i
        return self._plans.pop(i)

    def act(self, obs) -> int:
        if self.plan is None:
            if self.method == "dp" and self.batch > 1:
                self.plan = self._suite_plan()
            if self.plan is None:
                self.plan = plan_crossing(self.env, target_policy=self.target_policy, beam=self.beam,
                                          method=self.method, max_jerk_mps3=self.max_jerk_mps3)
        a = self.plan.actions[self._k] if self._k < len(self.plan.actions) else (
            len(self.env.accelerations("ego")) - 1 if self.plan.actions else 0)
        self._k += 1
        return a


__all__ = ["METHODS", "Plan", "plan_crossing", "OraclePolicy"]
