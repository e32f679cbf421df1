"""The oracle over a whole scenario suite at once (issue 12, "a fast oracle").

:func:`plan_suite` runs the oracle's search (:func:`agents.oracle.plan_crossing`,
``method="dp"``: breadth-first over decision steps, dominance on (ego speed,
target state), a beam of the furthest nodes) for many scenarios together. A
search layer holds the nodes of every scenario still searching, tagged by
scenario, so each numpy call of a layer serves the whole suite instead of one
scenario: the fixed cost per call (~100 calls a layer) is paid once per layer,
not once per layer and scenario. Each scenario keeps its own state, time limit
and target policy, and drops out at the layer where it finds its crossing, has
no node left or reaches its time limit.

Every step is the per-scenario search's, element by element, so the plans are
the same (same actions, crossing time and node count, checked by
``tests/agents/test_oracle_suite.py``):

* a target that ignores the ego (its policy's ``ignores_other``) is stepped by
  the reference's own scalar calls (``env.observe``, ``act``,
  ``world.advance``) beside the scenario's first node, once per layer, and its
  state is shared by all the scenario's nodes;
* a reactive target's nodes are observed together (:func:`envs.planning.observe`)
  and asked in one ``act_batch`` call per policy object (scenarios whose target
  is built from the same behaviour and parameters share one object);
* the ego's children are only those its actuator allows: under a jerk bound
  (``max_jerk_mps3``, or the ego's own ``jerk_limit_mps3``) the actions out of
  reach are never expanded, which the per-scenario search masks out after
  computing them (a third of the work there with the default actuator); which
  actions are in reach is looked up by the node's acceleration class
  (:func:`_reach_table`), not recomputed per node;
* the swept test runs only on the children of nodes near their target: a node
  that :func:`envs.planning.apart` clears under the strongest acceleration is
  cleared for all its actions (the test's own quick rejection would clear each);
* dominance and the beam are per scenario: the key gains the scenario, and the
  ``beam`` survivors of each scenario are its furthest, ties by where their key
  first appeared (the reference's dict order), as in
  :func:`agents.oracle._survivors`.

Scenarios are searched ``chunk`` at a time, which bounds the memory of the
back-pointers (one small integer pair per node and layer).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from agents.oracle import DEFAULT_BEAM, Plan, check_search_args, first_furthest, jerk_bound, target_for


def plan_suite(env, scenarios=None, target_policies=None, beam: int = DEFAULT_BEAM,
               max_jerk_mps3: float | None = None, chunk: int = 16) -> list[Plan]:
    """The oracle's plan for each scenario, from its initial state (as ``env.reset`` sets it).

    Parameters
    ----------
    env : the intersection (or roundabout) env whose world, action sets and
        observations the scenarios run in (a wrapper is unwrapped)
    scenarios : the scenarios (:class:`envs.scenarios.Scenario`); None: ``env.scenarios``
    target_policies : None, or one entry per scenario: the policy that drives its
        target, or None for the scenario's own behaviour (built through the
        registry, one object per distinct behaviour and parameters). Deterministic
        and stateless given the observation, as for :func:`agents.oracle.plan_crossing`
    beam, max_jerk_mps3 : see :func:`agents.oracle.plan_crossing`
    chunk : scenarios searched together (memory: back-pointers of ``chunk * beam`` nodes a layer)

    Returns
    -------
    One :class:`agents.oracle.Plan` per scenario, in order, equal to
    ``plan_crossing(env, method="dp")`` after ``env.reset`` on that scenario.
    """
    check_search_args(beam, max_jerk_mps3)
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    env = getattr(env, "unwrapped", env)
    scenarios = list(env.scenarios if scenarios is None else scenarios)
    if target_policies is None:
        target_policies = [None] * len(scenarios)
    target_policies = list(target_policies)
    if len(target_policies) != len(scenarios):
        raise ValueError(f"target_policies must hold one entry per scenario ({len(scenarios)}), "
                         f"got {len(target_policies)}")
    cache: dict = {}
    starts = []
    for sc, tp in zip(scenarios, target_policies):
        state = env.initial_states(sc)
        starts.append((state["ego"], state["target"], sc.duration_s, target_for(env, sc, tp, cache)))
    jerk = jerk_bound(env, max_jerk_mps3)
    plans: list[Plan] = []
    for lo in range(0, len(starts), chunk):
        plans += search(env, starts[lo:lo + chunk], beam, jerk)
    return plans


def search(env, starts: Sequence[tuple], beam: int, max_jerk_mps3: float | None) -> list[Plan]:
    """The layered search for several start states at once.

    ``starts``: per scenario ``(ego state, target state, duration_s, target policy)``
    (:class:`envs.kinematics.VehicleState`, s); ``max_jerk_mps3`` is the final bound
    (the actuator's already folded in). Nodes are kept scenario by scenario, each
    scenario's in the per-scenario search's order.
    """
    from aseq_marl.model.ops import ARRAY
    from envs import planning
    from envs.kinematics import VehicleState, advance, advance_free
    world = env.world
    dt = world.cfg.dt_s
    acc_e = np.asarray(env.accelerations("ego"), dtype=float)
    acc_t = np.asarray(env.accelerations("target"), dtype=float)
    n_e = len(acc_e)
    order_e = np.arange(n_e - 1, -1, -1)  # strongest acceleration first, as the reference
    a_order = acc_e[order_e]
    a_dt, half_a_dt2 = a_order * dt, 0.5 * a_order * dt * dt  # envs.kinematics.advance's products, once
    a_top = float(a_order.max())
    cap_e, cap_t = world.vehicles["ego"].max_speed_mps, world.vehicles["target"].max_speed_mps
    s_clear_e, s_clear_t = world.s_clear["ego"], world.s_clear["target"]
    da_max = None if max_jerk_mps3 is None else max_jerk_mps3 * dt + 1e-9
    m = len(starts)
    max_steps = np.array([int(round(d / dt)) for _, _, d, _ in starts], dtype=np.int64)
    pols = [p for _, _, _, p in starts]
    shared_scn = np.array([bool(getattr(p, "ignores_other", False)) for p in pols], dtype=bool)
    all_shared = bool(shared_scn.all())
    tgt = [t for _, t, _, _ in starts]  # a shared target's state, per scenario
    # reactive targets: one act_batch call per policy object and layer
    group_of: dict[int, int] = {}
    group_pol: list = []
    grp_scn = np.full(m, -1, dtype=np.int64)
    for i, p in enumerate(pols):
        if not shared_scn[i]:
            grp_scn[i] = group_of.setdefault(id(p), len(group_of))
            if grp_scn[i] == len(group_pol):
                group_pol.append(p)
    sid = np.arange(m, dtype=np.int64)  # the scenario of each node (nodes sorted by scenario)
    es, ev, ea = (np.array([getattr(e, k) for e, _, _, _ in starts], dtype=float) for k in "sva")
    col0, n_reach, cls_key = _reach_table(acc_e, a_order, da_max, ea)
    ec = np.arange(n_e + 1, n_e + 1 + m)  # each node's acceleration class (the roots': their own)
    ts, tv, ta = (np.array([getattr(t, k) for t in tgt], dtype=float) for k in "sva")
    plans: list[Plan | None] = [None] * m
    expanded = np.zeros(m, dtype=np.int64)
    parents: list[tuple[np.ndarray, np.ndarray]] = []  # per layer: (parent node, action index)
    for step in range(int(max_steps.max(initial=0))):
        n = es.size
        if n == 0:
            break
        counts = np.bincount(sid, minlength=m)
        expanded += counts * n_e
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])  # each scenario's first node
        live = np.flatnonzero(counts)
        here = ts < s_clear_t  # the target is still in play (once it has cleared it is frozen and harmless)
        ts2, tv2, ta2 = ts.copy(), tv.copy(), ta.copy()
        a_sw = ta.copy()  # the target's acceleration over the step, for the swept test
        shared = shared_scn[sid]
        if shared.any():
            sh_s, sh_v, sh_a = np.zeros(m), np.zeros(m), np.zeros(m)
            for i in live[shared_scn[live]]:
                t = tgt[i]
                if not t.s < s_clear_t:
                    continue
                f = first[i]  # beside the scenario's first node, as the per-scenario search asks
                e = VehicleState(float(es[f]), float(ev[f]), float(ea[f]))
                j = int(pols[i].act(env.observe("target", {"ego": e, "target": t})))
                tgt[i] = t2 = world.advance("target", t, float(acc_t[j]))
                sh_s[i], sh_v[i], sh_a[i] = t2.s, t2.v, t2.a
            rows = np.flatnonzero(shared & here)
            if rows.size:
                k = sid[rows]
                ts2[rows], tv2[rows], ta2[rows], a_sw[rows] = sh_s[k], sh_v[k], sh_a[k], sh_a[k]
        rows = np.flatnonzero(~shared & here)
        if rows.size:
            obs = planning.observe(env, "target", {"ego": es[rows], "target": ts[rows]},
                                {"ego": ev[rows], "target": tv[rows]}, {"ego": ea[rows], "target": ta[rows]})
            j = _target_actions(group_pol, grp_scn[sid[rows]], obs)
            a_here = acc_t[j]
            ds_t, v_t = advance(tv[rows], a_here, dt, cap_t, ARRAY)
            ts2[rows], tv2[rows], ta2[rows], a_sw[rows] = ts[rows] + ds_t, v_t, a_here, a_here
        near = here.copy()  # the nodes whose children need the swept test (the others cannot touch)
        near[here] = ~planning.apart(world, es[here], ev[here], ts[here], tv[here], a_top, a_sw[here])
        groups = target_groups(ts2, tv2, sid, all_shared)
        drop = _dominated(groups, es, ev, ~near, ec, col0, n_reach, a_dt, a_order, cap_e)
        c_par, c_col = _children(col0, n_reach, ec, drop)
        a_c, ev_c = a_order[c_col], ev[c_par]
        ds_e, v_e = advance_free(ev_c, a_c, dt, cap_e, ev_c + a_dt[c_col], (ev * dt)[c_par] + half_a_dt2[c_col])
        s_e = es[c_par] + ds_e
        ok = _collision_free(world, es, ev, ts, tv, a_sw, near, c_par, a_c)
        c_sid = sid[c_par]
        done = ok & (s_e >= s_clear_e)
        ended = np.zeros(m, dtype=bool)
        if done.any():
            for i in np.unique(c_sid[done]):
                lo, hi = np.searchsorted(c_sid, [i, i + 1])
                f = lo + int(np.argmax(np.where(done[lo:hi], s_e[lo:hi], -np.inf)))  # the first furthest
                actions = _backtrack(parents, int(c_par[f]), int(order_e[c_col[f]]))
                plans[i] = Plan(actions, round((step + 1) * dt, 9), int(expanded[i]))
                ended[i] = True
        ended |= max_steps <= step + 1  # at its time limit: no crossing
        keep = ok & ~done & ~ended[c_sid]
        if not keep.any():
            break
        flat = np.flatnonzero(keep)
        cs, cv, k_par, k_col, a_k = s_e[flat], v_e[flat], c_par[flat], c_col[flat], a_c[flat]
        ca = world.settled("ego", cv, a_k)  # the acceleration each child goes on from: its own or 0
        k_cls = np.where(ca == a_k, k_col, n_e)
        sel = survivors(cs, cv, sid[k_par], k_par, groups, beam,
                        None if max_jerk_mps3 is None else cls_key[k_cls])
        p = k_par[sel]
        parents.append((p.astype(np.int32), order_e[k_col[sel]].astype(np.int8)))
        es, ev, ea, ec = cs[sel], cv[sel], ca[sel], k_cls[sel]
        ts, tv, ta, sid = ts2[p], tv2[p], ta2[p], sid[p]
    return [pl if pl is not None else Plan([], None, int(expanded[i])) for i, pl in enumerate(plans)]


def _reach_table(acc_e: np.ndarray, a_order: np.ndarray, da_max: float | None, roots: np.ndarray):
    """The ego's reachable actions per acceleration class: ``(lo, count, key)``, class ``k``'s
    children are the action columns ``lo[k] .. lo[k] + count[k] - 1`` of ``a_order`` and
    ``key[k]`` is its part of the dominance key (``searchsorted(acc_e, a - 1e-9)``, as the
    per-scenario search takes it of a node's acceleration ``a``).

    A node's acceleration (the one it goes on from, :meth:`envs.world.World.settled`) is
    either its action's or 0, so its class is its action column ``c`` (``a_order[c]``), or
    ``n_e`` (0.0), or, at the root, ``n_e + 1 + i`` (``roots[i]``, the scenario's own). The
    reach is the per-scenario search's mask (``|a - ea| <= da_max``) taken once per class
    instead of once per node and layer; it is one run of columns since ``a_order`` is sorted.
    ``da_max`` None: every action."""
    cls_a = np.concatenate([a_order, [0.0], roots])
    n_e = a_order.size
    if da_max is None:
        lo, count = np.zeros(cls_a.size, dtype=np.int64), np.full(cls_a.size, n_e, dtype=np.int64)
    else:
        within = np.abs(a_order[None, :] - cls_a[:, None]) <= da_max
        lo, count = within.argmax(axis=1), within.sum(axis=1)
    return lo, count, np.searchsorted(acc_e, cls_a - 1e-9)


def _children(lo: np.ndarray, count: np.ndarray, ec: np.ndarray, drop=None) -> tuple[np.ndarray, np.ndarray]:
    """The children of the nodes of acceleration classes ``ec`` (see :func:`_reach_table`):
    ``(parent node, action column)``, node by node, each node's actions from the strongest
    acceleration down (the per-scenario search's order). ``drop``: None, or per node a bit mask
    of action columns (bit ``c``: column ``c``) whose children are left out (:func:`_dominated`)."""
    k = count[ec]
    if drop is None:
        c_par = np.repeat(np.arange(ec.size), k)
        return c_par, np.arange(c_par.size) + (lo[ec] - (np.cumsum(k) - k))[c_par]
    a = lo[ec]
    width = int(count.max(initial=0))
    if width > 8:  # wide reaches (no jerk bound): all children, then those not dropped
        c_par, c_col = _children(lo, count, ec)
        kept = np.flatnonzero(((drop[c_par] >> c_col) & 1) == 0)
        return c_par[kept], c_col[kept]
    # a node's reach is at most 8 columns from its lo: the columns it keeps, as offsets from lo, by table
    local = (~(drop >> a)) & ((np.int64(1) << k) - 1)
    offsets, n_set = _bit_table(width)
    kk = n_set[local]
    c_par = np.repeat(np.arange(ec.size), kk)
    j = np.arange(c_par.size) - (np.cumsum(kk) - kk)[c_par]
    return c_par, a[c_par] + offsets[local[c_par], j]


def _bit_table(width: int) -> tuple[np.ndarray, np.ndarray]:
    """For every mask of ``width`` bits: the positions of its set bits, ascending (row of a
    ``(2 ** width, width)`` table), and how many there are."""
    masks = np.arange(1 << width)
    bits = (masks[:, None] >> np.arange(width)) & 1
    n_set = bits.sum(axis=1)
    offsets = np.zeros((1 << width, max(width, 1)), dtype=np.int64)
    for m in range(1 << width):
        pos = np.flatnonzero(bits[m])
        offsets[m, :pos.size] = pos
    return offsets, n_set


def _dominated(groups, es, ev, far, ec, lo, count, a_dt, a_order, cap: float):
    """Per node a bit mask of the action columns whose children dominance would discard
    whatever they are (None: none); :func:`_children` leaves them out.

    A child's motion, swept test and dominance key depend on its parent's arc length, speed,
    target state and on its action, never on the parent's acceleration (that only sets which
    actions are in reach). Take the nodes of one block: one target group (``groups``, the
    parents' next target state) and one quantised speed, in node order, i.e. furthest first.
    For an action, the block's first node that has it in reach and cannot touch its target this
    step (``far``) makes a collision-free child; a later node's child by that action has the same
    key, is no further and comes after it, so it can neither win its key, nor be where the key
    first appeared, nor be the first furthest crossing. That holds at once when the block's
    nodes have one exact speed. When their speeds differ (in the last bits) only where every
    action takes the block's slowest and fastest speed to children of one quantised speed and one
    settled class (:func:`_same_child_keys`; all speeds between then do too) and the node trails
    the block's last far node before it by more than the arc lengths' spread (:func:`_spread_bound`)."""
    n = ev.size
    if n < 2 or not far.any():
        return None
    vq = _quantised(ev, 1e6)
    vbits = max(int(vq.max()).bit_length(), 1)
    gbits = max(int(groups.max()).bit_length(), 1)
    nbits = max(int(n).bit_length(), 1)
    if vq.min() < 0 or gbits + vbits + nbits > 62:  # pragma: no cover
        return None
    packed = groups << vbits
    packed |= vq
    packed <<= nbits
    packed |= np.arange(n, dtype=np.int64)
    packed.sort()  # by block, then node
    order = packed & ((1 << nbits) - 1)
    packed >>= nbits
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(packed[1:], packed[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    size = np.diff(np.append(starts, n))
    ec_s, far_s = ec[order], far[order]
    es_s = es[order]
    reach = ((np.int64(1) << count) - 1) << lo  # per class: its columns as a bit mask
    w = np.where(far_s, reach[ec_s], 0)
    ev_s = ev[order]
    u_lo, u_hi = np.minimum.reduceat(ev_s, starts), np.maximum.reduceat(ev_s, starts)
    mixed = np.flatnonzero(u_lo != u_hi)
    cov = np.zeros(n, dtype=np.int64)  # the columns covered by the block's earlier far nodes
    last_es = np.full(n, -np.inf) if mixed.size else None  # the arc length of the block's last far node before
    for r in range(1, int(size.max())):
        at = starts[size > r] + r
        cov[at] = cov[at - 1] | w[at - 1]
        if last_es is not None:
            last_es[at] = np.where(far_s[at - 1], es_s[at - 1], last_es[at - 1])
    if mixed.size:  # blocks whose exact speeds differ: the conditions above
        blk = np.repeat(np.arange(starts.size), size)
        safe = np.ones(starts.size, dtype=bool)
        safe[mixed] = _same_child_keys(u_lo[mixed], u_hi[mixed], a_dt, a_order, cap)
        margin = np.zeros(starts.size)
        margin[mixed] = _spread_bound(u_lo[mixed], u_hi[mixed], a_order, cap)
        m_b = margin[blk]
        cov[~(safe[blk] & ((m_b == 0.0) | (last_es - es_s > m_b)))] = 0
    if not cov.any():
        return None
    drop = np.empty(n, dtype=np.int64)
    drop[order] = cov
    return drop


def _same_child_keys(u_lo, u_hi, a_dt, a_order, cap: float) -> np.ndarray:
    """Per pair of speeds ``u_lo <= u_hi`` (m/s): True where every action (``a_order``, its
    ``a_dt = a * dt``) takes both to children of the same quantised speed (1e-6 m/s) and the
    same settled acceleration (:meth:`envs.world.World.settled`): the children's speeds are
    :func:`envs.kinematics.advance_free`'s (clipped free motion), monotone in the parent's
    speed, so every speed between gives that key too."""
    same = np.ones(u_lo.size, dtype=bool)
    keys = []
    for u in (u_lo, u_hi):
        v = np.minimum(np.maximum(u[:, None] + a_dt[None, :], 0.0), cap)
        keys.append((_quantised(v, 1e6), ((v <= 0.0) & (a_order < 0.0)) | ((v >= cap) & (a_order > 0.0))))
    for k0, k1 in zip(*keys):
        same &= (k0 == k1).all(axis=1)
    return same


def _spread_bound(u_lo, u_hi, a_order, cap: float) -> np.ndarray:
    """An upper bound (m) of how much one action's step length differs between two speeds in
    ``[u_lo, u_hi]``, plus the rounding of the arc lengths: the step's length grows with the
    speed at most by ``dt`` per m/s in free motion or at the cap and by ``v / |a|`` when braking
    to a stop, so ``(1 + cap / min |a|)`` per m/s bounds it (generously, times 4), and 1e-9 m
    covers the floating-point rounding of arc lengths of a few hundred metres."""
    a_min = float(np.abs(a_order[a_order != 0.0]).min(initial=1.0))
    return (u_hi - u_lo) * 4.0 * (1.0 + cap / a_min) + 1e-9


def _collision_free(world, es, ev, ts, tv, a_sw, near, c_par, a_c) -> np.ndarray:
    """Per child (parent ``c_par``, acceleration ``a_c``): True unless the swept test finds a
    contact over the step (``a_sw``: each node's target acceleration).

    ``near``: the nodes whose target is still in play and that :func:`envs.planning.apart` does not
    clear under the strongest acceleration (a node it clears is cleared for all its children:
    the test's own quick rejection would clear each of them); only their children are tested,
    each node's poses once."""
    from envs import planning
    ok = np.ones(c_par.size, dtype=bool)
    rows = np.flatnonzero(near)
    if not rows.size:
        return ok
    at = np.flatnonzero(near[c_par])
    node = np.cumsum(near) - 1  # a node's row among the near ones
    ok[at] = ~planning.swept_collision(world, es[rows], ev[rows], ts[rows], tv[rows], a_c[at], a_sw[c_par[at]],
                                    rows=node[c_par[at]])
    return ok


def _target_actions(group_pol: list, grp: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """The reactive targets' action indices for the observation rows ``obs``, row ``r`` asked of
    ``group_pol[grp[r]]`` (``act_batch`` on all its rows at once, else ``act`` row by row)."""
    j = np.empty(len(obs), dtype=np.int64)
    present = np.unique(grp) if len(group_pol) > 1 else np.array([0])
    for g in present:
        rows = slice(None) if present.size == 1 else np.flatnonzero(grp == g)
        pol, o = group_pol[g], obs[rows]
        act_batch = getattr(pol, "act_batch", None)
        j[rows] = (np.asarray(act_batch(o), dtype=np.int64) if act_batch is not None
                   else np.fromiter((int(pol.act(r)) for r in o), dtype=np.int64, count=len(o)))
    return j


def target_groups(ts2, tv2, sid, one_target: bool = False) -> np.ndarray:
    """Per node its target group (int64): the dense id of (scenario ``sid``, the node's next target
    state ``ts2, tv2``: arc length to 1 mm, speed to 1e-6 m/s), the target part of the dominance
    key. ``one_target``: every scenario's nodes share one target state (targets that ignore the
    ego), so the group is the scenario alone."""
    if one_target:
        return sid.astype(np.int64, copy=True)
    tq = _quantised(ts2, 1e3)
    tvq = _quantised(tv2, 1e6)
    tbits = max(int(tvq.max()).bit_length(), 1)
    qbits = max(int(tq.max()).bit_length(), 1)
    sbits = max(int(sid.max()).bit_length(), 1)
    if tq.min() < 0 or tvq.min() < 0 or sbits + qbits + tbits > 62:  # pragma: no cover
        raise OverflowError("oracle search keys do not fit in 63 bits")
    tq <<= tbits
    tq |= tvq
    return dense_ids(tq | (sid << (qbits + tbits)))


def survivors(cs, cv, c_sid, k_par, groups, beam: int, extra=None) -> np.ndarray:
    """Indices into the candidates ``cs, cv`` (ego arc length and speed; ``c_sid`` their
    scenario, ``k_par`` their parent node) that survive into the next layer: per scenario
    exactly :func:`agents.oracle._survivors`.

    The dominance key is (the parent's target group ``groups[k_par]``, :func:`target_groups`:
    scenario and next target state; ego speed to 1e-6 m/s, ``extra``); per key the furthest
    candidate survives, the first among equals; each scenario's survivors are ranked by
    arc length (descending), ties by where their key first appeared, and its first ``beam``
    are kept. The result is ordered by scenario, then by that rank.
    """
    m = cs.size
    key = groups[k_par]
    kbits = max(int(key.max()).bit_length(), 1)
    vq = _quantised(cv, 1e6)
    vbits = max(int(vq.max()).bit_length(), 1)
    key <<= vbits
    key |= vq
    kbits += vbits
    if extra is not None:  # a further small non-negative integer joins the key (the action under a jerk bound)
        ebits = max(int(extra.max()).bit_length(), 1)
        key <<= ebits
        key |= extra
        kbits += ebits
    ibits = max(int(m).bit_length(), 1)
    win, first = first_furthest(key, cs, ibits if kbits + ibits <= 62 else None)
    w_sid = c_sid[win]
    order = _ranked(cs[win], w_sid, first, ibits)
    w_sid = w_sid[order]
    counts = np.bincount(w_sid)
    if counts.max() > beam:
        rank = np.arange(order.size) - (np.cumsum(counts) - counts)[w_sid]
        order = order[rank < beam]
    return win[order]


def _quantised(x: np.ndarray, scale: float) -> np.ndarray:
    """``np.rint(x * scale).astype(np.int64)``, with one temporary less."""
    q = x * scale
    np.rint(q, out=q)
    return q.astype(np.int64)


def dense_ids(v: np.ndarray) -> np.ndarray:
    """``np.unique(v, return_inverse=True)[1]``: each element's rank among the distinct values of
    ``v`` (int64), from the runs of equal neighbours: a layer's nodes come scenario by scenario and
    children next to each other share their parent's target state, so there are several times
    fewer runs than nodes, and only the runs' values are sorted."""
    if not v.size:
        return np.zeros(0, dtype=np.int64)
    new = np.empty(v.size, dtype=bool)
    new[0] = True
    np.not_equal(v[1:], v[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    _, inv = np.unique(v[starts], return_inverse=True)
    return np.repeat(inv.reshape(-1).astype(np.int64, copy=False), np.diff(np.append(starts, v.size)))


def _ranked(s: np.ndarray, sid: np.ndarray, first: np.ndarray, fbits: int) -> np.ndarray:
    """``np.lexsort((first, -s, sid))``: the order by scenario, then arc length (descending),
    then first appearance (distinct integers below ``2 ** fbits``), as one sort of packed
    integers (scenario, the dense rank of ``-s``, ``first``): equal arc lengths are common
    (nodes at a standstill), and a lexsort of three keys costs several such sorts."""
    o = np.argsort(-s)
    so = s[o]
    step = np.empty(s.size, dtype=np.int64)
    step[:1] = 0
    np.not_equal(so[1:], so[:-1], out=step[1:])
    rank = np.empty(s.size, dtype=np.int64)
    rank[o] = np.cumsum(step)
    rbits = max(int(rank.max(initial=0)).bit_length(), 1)
    sbits = max(int(sid.max(initial=0)).bit_length(), 1)
    if sbits + rbits + fbits > 62:  # pragma: no cover
        return np.lexsort((first, -s, sid))
    return np.argsort((((sid.astype(np.int64) << rbits) | rank) << fbits) | first)


def _backtrack(parents, k: int, last: int) -> list[int]:
    """The actions from the root to node ``k`` of the last layer, then ``last``."""
    actions = [last]
    for par, act in reversed(parents):
        actions.append(int(act[k]))
        k = int(par[k])
    return actions[::-1]


__all__ = ["plan_suite"]
