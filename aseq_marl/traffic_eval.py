"""Evaluating an ego among traffic: scenarios with any number of vehicles.

:func:`evaluate_traffic` plays an ego policy on every scenario of a traffic suite (vehicle
lists, e.g. ``traffic:N:SEED:K``) in :class:`envs.traffic.TrafficEnv` and reports, per
scenario, the paper's metrics of the ego (:func:`aseq_marl.metrics.episode_metrics`: whether
it collided, its crossing time, comfort, the distance to the nearest vehicle) together with
the oracle's crossing time against every other vehicle's realised trajectory
(:mod:`agents.oracle_traffic`) and ``avoidable``: True when the oracle crossed that scenario
without a collision (so a collision of the ego there was avoidable). The summary counts
collisions, avoidable collisions and time-outs, and gives the median crossing time over the
oracle's.

The egos are the scripted ones (:data:`agents.scripted.EGO_POLICIES`, reading the duel layout
against the most relevant vehicle, :class:`agents.policy.Leading`) and ASEQ runs, a table
trained in the two-vehicle world playing a game per conflicting vehicle
(:class:`agents.aseq_traffic.ASEQTrafficPolicy`); the torchrl baselines play the two-vehicle
env only.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from aseq_marl.metrics import episode_metrics, summarize
from aseq_marl.model.files import save_figure

TRAFFIC_POLICIES_NOTE = ("among traffic the scripted egos (constant, yielding, brake, accelerate, random) and ASEQ runs "
                         "play; the torchrl baselines are trained on the two-vehicle env")


def is_traffic_suite(scenarios) -> bool:
    """Whether a suite (a spec, a path or a list) holds vehicle-list scenarios."""
    if isinstance(scenarios, str) and scenarios.startswith("traffic:"):
        return True
    if isinstance(scenarios, (list, tuple)):
        return any(getattr(sc, "vehicles", ()) for sc in scenarios)
    return False


def ego_policy(name: str, env, rule: str = "cautious"):
    """The ego ``name`` among traffic: a scripted ego reading the duel layout against the most
    relevant vehicle, or an ASEQ run (a run folder or checkpoint of ``aseq train``) playing a
    game per conflicting vehicle (:class:`agents.aseq_traffic.ASEQTrafficPolicy`)."""
    from agents.policy import Leading
    from agents.scripted import EGO_POLICIES, make_ego_policy
    from aseq_marl.experiments import check_name_clash
    check_name_clash(name)  # a built-in name that is also a path is ambiguous
    if name in EGO_POLICIES:
        return Leading(make_ego_policy(name, env.accelerations("ego")))
    p = Path(name)
    if p.exists() and ((p / "checkpoint.npz").is_file() or p.suffix == ".npz"):
        from agents.aseq_agent import load_table
        from agents.aseq_traffic import ASEQTrafficPolicy
        from aseq_marl.training import tom_model_for
        q, cfg, _ = load_table(p)
        return ASEQTrafficPolicy(cfg, q, env, tom_model=tom_model_for(cfg), rule=rule)
    raise ValueError(f"policy {name!r} cannot play among traffic: {TRAFFIC_POLICIES_NOTE}")


def evaluate_traffic(policy: str, scenarios, out: str | Path | None = None, record_dir=None, seed: int = 0,
                     oracle: bool = True, progress: bool = False, env_config=None, rule: str = "cautious") -> dict:
    """Evaluate the scripted ego ``policy`` on a traffic suite (module docstring); with ``out``
    the result is written there as JSON (atomically), with ``record_dir`` one rerun recording
    per scenario (:func:`aseq_marl.recording.record_traffic_episode`); ``rule``: how an ASEQ ego
    combines its games (:attr:`agents.aseq_traffic.ASEQTrafficPolicy.RULES`)."""
    from agents.oracle_traffic import plan_traffic_crossing
    from agents.registry import make_target_policy
    from aseq_marl.episode import run_traffic_episode
    from envs.scenarios import load_scenarios
    from envs.traffic import TrafficEnv
    suite = load_scenarios(scenarios) if isinstance(scenarios, (str, Path)) else list(scenarios)
    env = TrafficEnv(suite, env_config)
    for sc in suite:  # every target's behaviour is known before anything runs
        for v in sc.vehicles:
            if v.role == "target":
                make_target_policy(v.behavior, env.accelerations_of("target"), **dict(v.params))
    pol = ego_policy(policy, env, rule)
    rows, metrics = [], []
    bar = _bar(len(suite), policy) if progress else None
    for sc in suite:
        log = run_traffic_episode(env, {"ego": pol}, seed=seed, scenario=sc.name)
        m = episode_metrics(log)
        metrics.append(m)
        row = m.to_dict()
        row["collisions"] = [[t, a, b] for t, a, b in log.collisions]
        row["vehicles"] = len(log.vehicles)
        row["timed_out"] = bool(log.cleared_time_s.get("ego") is None and not log.collided)
        if oracle:
            plan = plan_traffic_crossing(env, log)
            row["oracle_crossing_time_s"] = plan.crossing_time_s
            row["avoidable"] = plan.crossing_time_s is not None
        if record_dir is not None:
            from aseq_marl.recording import record_traffic_episode
            from aseq_marl.recording.recorder import recording_path
            Path(record_dir).mkdir(parents=True, exist_ok=True)
            record_traffic_episode(log, env, recording_path(record_dir, sc.name))
        rows.append(row)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    summary = summarize(metrics)
    summary["time_outs"] = sum(r["timed_out"] for r in rows)
    summary["vehicles"] = sorted({r["vehicles"] for r in rows})
    if oracle:
        summary["avoidable_collisions"] = sum(r["collided"] and r["avoidable"] for r in rows)
        ratios = [r["crossing_time_s"] / r["oracle_crossing_time_s"] for r in rows
                  if r["crossing_time_s"] and r["oracle_crossing_time_s"]]
        summary["crossing_time_ratio_to_oracle"] = {"median": float(np.median(ratios)) if ratios else None,
                                                    "n": len(ratios)}
        summary["oracle_crossings"] = sum(r["avoidable"] for r in rows)
    result = {"policy": policy, "scenarios": rows, "summary": summary, "kind": "traffic"}
    if out is not None:
        from aseq_marl.runs import atomic_write_text
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(out), json.dumps(result, indent=2, default=_json_default))
    return result


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    raise TypeError(f"cannot write {type(x).__name__} to JSON")


def _bar(total: int, what: str):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, desc=f"traffic eval {what}", unit="episode")


def summary_table(results: dict[str, dict]) -> str:
    """A markdown table of :func:`evaluate_traffic` results (``{label: result}``): episodes,
    vehicles, collisions, avoidable collisions, time-outs, the oracle's crossings and the median
    crossing time over the oracle's, one row per result."""
    head = ("| run | policy | vehicles | episodes | collisions | avoidable | time-outs | oracle crossed | "
            "median crossing / oracle |\n|---|---|---|---|---|---|---|---|---|")
    rows = []
    for label, r in results.items():
        s = r["summary"]
        ratio = (s.get("crossing_time_ratio_to_oracle") or {}).get("median")
        rows.append(f"| {label} | {Path(r['policy']).name} | {', '.join(map(str, s['vehicles']))} | {s['episodes']} | "
                    f"{s['collisions']} | {s.get('avoidable_collisions', '-')} | {s['time_outs']} | "
                    f"{s.get('oracle_crossings', '-')} | {'-' if ratio is None else f'{ratio:.3f}'} |")
    return "\n".join([head] + rows) + "\n"


def plot_routes(layout: str, path: str | Path) -> Path:
    """A figure of a junction's 12 routes and, beside it, the kind of conflict of every pair of
    routes (a 12 x 12 grid: crossing, merging, following, none), written to ``path`` (PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from aseq_marl.model.config import WorldConfig
    from envs.routes import CONFLICT_KINDS, ROUTES, Junction
    j = Junction(WorldConfig(layout=layout))
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.6))
    colors = {"S": "tab:blue", "N": "tab:red", "E": "tab:green", "W": "tab:purple"}
    reach = 3.0 * j.half_box + 6.0
    for r in ROUTES:
        p = j.path(r)
        x, y, h = p.poses(np.linspace(0.0, p.length, 4000))
        near = (np.abs(x) < reach) & (np.abs(y) < reach)
        ax.plot(x[near], y[near], color=colors[r[0]], lw=1.2, alpha=0.8, label=f"from {r[0]}" if r.endswith("straight") else None)
        k = np.flatnonzero(near)[-1]  # an arrow where the route leaves the drawing
        ax.annotate("", xy=(x[k], y[k]), xytext=(x[k] - 2 * np.cos(h[k]), y[k] - 2 * np.sin(h[k])),
                    arrowprops=dict(arrowstyle="->", color=colors[r[0]]))
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    ax.set_title(f"{layout}: the 12 routes (colour: approach)")
    ax.legend(loc="lower left", fontsize=8)
    code = {None: 0, **{k: i + 1 for i, k in enumerate(CONFLICT_KINDS)}}
    grid = np.array([[code[(j.conflict(a, b) or type("n", (), {"kind": None})).kind] for b in ROUTES] for a in ROUTES])
    im = bx.imshow(grid, cmap=matplotlib.colors.ListedColormap(["white", "tab:red", "tab:orange", "tab:blue"]), vmin=0, vmax=3)
    bx.set_xticks(range(12), ROUTES, rotation=90, fontsize=7)
    bx.set_yticks(range(12), ROUTES, fontsize=7)
    bx.set_title("conflict of every pair of routes")
    cb = fig.colorbar(im, ax=bx, ticks=[0.4, 1.1, 1.9, 2.6], fraction=0.046)
    cb.ax.set_yticklabels(["none", *CONFLICT_KINDS])
    fig.tight_layout()
    out = Path(path)
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out
