"""Reference transitions of the two-vehicle world, recorded from the duel env
(``envs.intersection.IntersectionEnv``) before the world core was rewritten.

Each recorded case is a layout, an actuator and a suite; every episode is played with
actions drawn from a seeded generator (both agents, uniform over their action
sets, held for a random 1-8 steps so that vehicles both stop and cross), and every
transition is stored: the actions, each agent's observation, reward, termination,
truncation, the collision and cleared flags and the vehicles' path states
``(s, v, a)``. The file is ``data/reference_transitions.npz``; regenerate it only
on purpose (``python tests/envs/reference_transitions.py --write``), since the tests
of the world core compare against it transition by transition.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

DATA = Path(__file__).parent / "data" / "reference_transitions.npz"
AGENTS = ("ego", "target")

CASES = {
    "paper": dict(suite="paper", layout="intersection", jerk=None, seed=1),
    "random": dict(suite="random:60:11", layout="intersection", jerk=None, seed=2),
    "random_jerk": dict(suite="random:30:12", layout="intersection", jerk=10.0, seed=3),
    "roundabout": dict(suite="random:30:13", layout="roundabout", jerk=None, seed=4),
}
"""case name -> how it is played (suite spec, world layout, both vehicles' jerk limit, action seed)"""


def make_config(layout: str, jerk: float | None):
    import dataclasses

    from aseq_marl.model.config import EnvConfig, WorldConfig
    cfg = WorldConfig(layout=layout)
    if jerk is not None:
        cfg = dataclasses.replace(cfg, ego=dataclasses.replace(cfg.ego, jerk_limit_mps3=jerk),
                                  target=dataclasses.replace(cfg.target, jerk_limit_mps3=jerk))
    return EnvConfig(world=cfg)


def play(env, seed: int) -> dict[str, np.ndarray]:
    """Every transition of ``env`` over all its scenarios, in order, under seeded random actions.
    Rows are transitions; agent columns follow :data:`AGENTS` (entries of an agent that did not
    act are NaN, and its flags False)."""
    rng = np.random.default_rng(seed)
    rows: dict[str, list] = {k: [] for k in ("episode", "action", "obs", "reward", "term", "trunc", "live",
                                            "collided", "cleared", "state", "accel")}
    n = {a: env.action_space(a).n for a in AGENTS}
    for ep, sc in enumerate(env.scenarios):
        obs, _ = env.reset(options={"scenario": sc.name})
        held = {a: (int(rng.integers(n[a])), 0) for a in AGENTS}
        while env.agents:
            act = {}
            for a in AGENTS:
                idx, left = held[a]
                if left <= 0:
                    idx, left = int(rng.integers(n[a])), int(rng.integers(1, 9))
                held[a] = (idx, left - 1)
                act[a] = idx
            live = list(env.agents)
            obs, rew, te, tr, inf = env.step({a: act[a] for a in live})
            nan = np.full(20, np.nan, dtype=np.float32)
            rows["episode"].append(ep)
            rows["action"].append([act[a] for a in AGENTS])
            rows["obs"].append([obs.get(a, nan) for a in AGENTS])
            rows["reward"].append([rew.get(a, np.nan) for a in AGENTS])
            rows["term"].append([te.get(a, False) for a in AGENTS])
            rows["trunc"].append([tr.get(a, False) for a in AGENTS])
            rows["live"].append([a in live for a in AGENTS])
            rows["collided"].append(env.collided)
            rows["cleared"].append([bool(inf[a]["cleared"]) if a in inf else False for a in AGENTS])
            rows["accel"].append([inf[a]["accel"] if a in inf else np.nan for a in AGENTS])
            rows["state"].append([[env.vehicles[a].s, env.vehicles[a].v, env.vehicles[a].a] for a in AGENTS])
    return {k: np.asarray(v) for k, v in rows.items()}


def record() -> dict[str, np.ndarray]:
    from envs.intersection import IntersectionEnv
    out = {}
    for name, case in CASES.items():
        env = IntersectionEnv(case["suite"], make_config(case["layout"], case["jerk"]))
        for k, v in play(env, case["seed"]).items():
            out[f"{name}/{k}"] = v
    return out


def load() -> dict[str, dict[str, np.ndarray]]:
    with np.load(DATA) as f:
        flat = {k: f[k] for k in f.files}
    return {name: {k.split("/", 1)[1]: v for k, v in flat.items() if k.startswith(name + "/")} for name in CASES}


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("pass --write to overwrite " + str(DATA))
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    data = record()
    DATA.parent.mkdir(exist_ok=True)
    np.savez_compressed(DATA, **data)
    for name in CASES:
        print(name, len(data[f"{name}/episode"]), "transitions,", int(data[f"{name}/collided"].sum()), "collision steps",
              int(data[f"{name}/cleared"].any(axis=1).sum()), "clears", int(data[f"{name}/trunc"].any(axis=1).sum()), "truncs")
