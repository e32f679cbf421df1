"""ToM order against target type (``aseq tom-order``): train the ego at each order, evaluate it on every target.

For each ToM order ``k`` and each seed, one ASEQ ego is trained (order 0 is
case B, order k >= 1 is case C with ``tom.order = k``; everything else at the
defaults) on **one mixed suite** holding every requested target behaviour in
equal shares, then played greedily on one held-out suite per target type
(``n_eval`` scenarios each, seeded apart from the training and validation
suites, the same for every order and seed so that the comparison is paired).
The oracle plays every held-out suite once, for the crossing-time ratio.

Why one mixed suite, not one run per target type: the ego must not know the
target's type in advance — that is what the belief is for. An ego trained on
deceptive targets alone learns to distrust every feint without any theory of
mind, and would say nothing about order. With the mix, an order helps only
if its belief tells the types apart at the moment the decision is made.

A target is a registered behaviour name (:func:`agents.registry.behaviors`,
e.g. ``learned`` once it is registered, with the parameters its factory
defaults to) or a scenario file (TOML, any behaviours and parameters, e.g.
learned targets with their checkpoints): a behaviour name gets a random
suite for training and one for evaluation; a file's scenarios join the
training mix as they are and are also its evaluation suite (it is then not
held out: the report says so).

Jobs run through the sweep layer (:func:`aseq_marl.sweep.run_jobs`), so all
cores are used. Output in ``out``: ``report.md`` (a table with mean ± 95 % CI
over seeds), ``tom_order.png``, ``results.json``, ``train_suite.toml`` and the
run folders under ``runs/``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from aseq_marl.metrics import mean_ci
from aseq_marl.model.files import save_figure

RESULT_FILE = "tom_order_result.json"
"""a finished (order, seed) job's outcomes, in its run folder"""
TRAIN_SUITE_SEED = 4101
"""seed of the mixed training suite (the validation suite is the same file: see SuiteConfig.file)"""
EVAL_SUITE_SEED = 5301
"""held-out suite of the i-th behaviour target: seed EVAL_SUITE_SEED + i"""


def _target_suites(targets: list[str], n_train: int, n_eval: int) -> tuple[list, dict[str, list], dict[str, bool]]:
    """(training scenarios, {target: held-out scenarios}, {target: held out?})."""
    from agents.registry import behaviors, check_scenarios
    from envs.scenarios import ScenarioError, load_scenarios, random_suite
    names = [t for t in targets if not t.endswith(".toml")]
    unknown = [t for t in names if t not in behaviors()]
    if unknown:
        raise ScenarioError(f"--targets: {unknown} are neither registered behaviours (known: "
                            f"{', '.join(behaviors())}) nor scenario files (.toml)")
    train = random_suite(n_train, TRAIN_SUITE_SEED, behaviors={t: 1.0 for t in names}, prefix="train") if names else []
    evals, held = {}, {}
    for i, t in enumerate(targets):
        if t.endswith(".toml"):
            sc = load_scenarios(t)
            train += sc
            evals[Path(t).stem], held[Path(t).stem] = sc, False
        else:
            evals[t] = random_suite(n_eval, EVAL_SUITE_SEED + i, behaviors={t: 1.0}, prefix=f"eval_{t}")
            held[t] = True
    check_scenarios(train)
    for sc in evals.values():
        check_scenarios(sc)
    return train, evals, held


def order_config(order: int, episodes: int | None, train_file: str):
    """The agent config of ToM order ``order``: case B for 0, case C with ``tom.order`` for k >= 1."""
    from agents.aseq_agent import AgentConfig
    cfg = AgentConfig(ablation="B") if order == 0 else AgentConfig(ablation="C", tom=AgentConfig().tom.replace(order=order))
    cfg = cfg.replace(suite=cfg.suite.replace(file=train_file))
    if episodes is not None:
        cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=episodes))
    return cfg


def _outcomes(metrics) -> dict:
    return {"collisions": int(sum(m.collided for m in metrics)),
            "timeouts": int(sum(m.crossing_time_s is None and not m.collided for m in metrics)),
            "episodes": len(metrics),
            "crossing_times_s": [m.crossing_time_s for m in metrics]}


def _train_job(order: int, seed: int, cfg_dict: dict, run_dir: str, evals: dict) -> dict:
    """One (order, seed): train, then play every held-out suite (runs in a worker). The result is
    also written to ``run_dir/RESULT_FILE``; a run folder that holds one with the same config and
    targets is not run again (an interrupted experiment continues where it stopped)."""
    from agents.aseq_agent import AgentConfig
    from aseq_marl.experiments import run_suite
    from aseq_marl.runs import atomic_write_text, read_json
    from aseq_marl.training import train
    done = Path(run_dir) / RESULT_FILE
    if done.is_file():
        prev = read_json(done)
        if isinstance(prev, dict) and prev.get("config") == cfg_dict and sorted(prev.get("targets", {})) == sorted(evals):
            return prev
    cfg = AgentConfig.from_dict(cfg_dict, check_inert=False)  # a job: the dict of a config built here
    res = train(cfg, seed=seed, out_dir=run_dir, progress=False, force=True)
    out = {"order": order, "seed": seed, "train_seconds": res.seconds, "plateau_episode": res.plateau_episode,
           "selected_episode": res.selected_episode, "targets": {}}
    for name, suite in evals.items():
        out["targets"][name] = _outcomes(run_suite(run_dir, suite, seed=seed)[1])
    atomic_write_text(done, json.dumps(_clean({**out, "config": cfg_dict})))
    return out


def _oracle_job(name: str, suite: list, path: str | None = None) -> dict:
    """The oracle on one held-out suite; with ``path``, kept there and reused when it holds the
    same scenarios (the oracle is deterministic)."""
    from aseq_marl.experiments import run_suite
    from aseq_marl.runs import atomic_write_text, read_json
    names = [sc.name for sc in suite]
    if path is not None and Path(path).is_file():
        prev = read_json(Path(path))
        if isinstance(prev, dict) and prev.get("scenarios") == names:
            return prev
    out = {"target": name, **_outcomes(run_suite("oracle", suite)[1])}
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(path), json.dumps(_clean({**out, "scenarios": names})))
    return out


def _job(kind: str, *args):
    """A job of the single pool: ``("train", ...)`` or ``("oracle", ...)``."""
    return _train_job(*args) if kind == "train" else _oracle_job(*args)


def _clean(x):
    """``x`` with NaN and infinities as None (strict JSON)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def _ratios(times, oracle_times) -> list[float]:
    return [t / o for t, o in zip(times, oracle_times) if t and o]


def summarize(runs: list[dict], oracle: dict[str, dict], orders: list[int], targets: list[str]) -> list[dict]:
    """One row per (target, order): per-seed outcomes and mean ± 95 % CI over seeds."""
    rows = []
    for t in targets:
        for k in orders:
            per = sorted((r for r in runs if r["order"] == k), key=lambda r: r["seed"])
            if not per:
                continue
            cells = [r["targets"][t] for r in per]
            coll = [c["collisions"] for c in cells]
            tout = [c["timeouts"] for c in cells]
            ct = [float(np.mean([x for x in c["crossing_times_s"] if x])) if any(c["crossing_times_s"]) else math.nan
                  for c in cells]
            ratio = [float(np.mean(r)) if t in oracle and (r := _ratios(c["crossing_times_s"],
                                                                             oracle[t]["crossing_times_s"]))
                     else math.nan for c in cells]
            rows.append({"target": t, "order": k, "seeds": [r["seed"] for r in per], "episodes": cells[0]["episodes"],
                         "collisions": coll, "timeouts": tout, "crossing_time_s": ct, "ratio_to_oracle": ratio,
                         **{f"{key}_mean_ci": mean_ci(vals)[:2] for key, vals in
                            (("collisions", coll), ("timeouts", tout), ("crossing_time_s", ct),
                             ("ratio_to_oracle", ratio))}})
    return rows


def goal_check(rows: list[dict], deceptive: str = "deceptive") -> list[str]:
    """The issue's goal, order 2 against order 1: at most 1 collision in every deceptive suite per
    seed, no more collisions than order 1 against any other target, crossing time within 5 %."""
    by = {(r["target"], r["order"]): r for r in rows}
    orders = {r["order"] for r in rows}
    if not {1, 2} <= orders:
        return ["(orders 1 and 2 are needed for the goal check)"]
    out = []
    if (deceptive, 2) in by:
        c = by[(deceptive, 2)]["collisions"]
        out.append(f"- order 2 against `{deceptive}`: collisions per seed {c} (order 1: "
                   f"{by[(deceptive, 1)]['collisions']}) — goal ≤ 1 per seed: {'met' if max(c) <= 1 else 'not met'}")
    worse = [f"`{t}` ({by[(t, 1)]['collisions']} -> {by[(t, 2)]['collisions']})" for (t, k) in by
             if k == 2 and t != deceptive and sum(by[(t, 2)]["collisions"]) > sum(by[(t, 1)]["collisions"])]
    out.append("- new collisions at order 2 against the other targets: " + (", ".join(worse) if worse else "none"))
    slow = []
    for (t, k), r in by.items():
        if k != 2:
            continue
        a, b = r["crossing_time_s_mean_ci"][0], by[(t, 1)]["crossing_time_s_mean_ci"][0]
        if math.isfinite(a) and math.isfinite(b):
            slow.append(f"`{t}` {100 * (a / b - 1):+.1f} %")
    out.append("- crossing time of order 2 relative to order 1 (goal: within 5 %): " + ", ".join(slow))
    return out


def _cell(mc, digits=2) -> str:
    m, ci = mc
    if m is None or not math.isfinite(m):
        return "–"
    return f"{m:.{digits}f}" if not math.isfinite(ci) else f"{m:.{digits}f} ± {ci:.{digits}f}"


def table_markdown(rows: list[dict], oracle: dict[str, dict], held: dict[str, bool]) -> str:
    L = ["| target | order | collisions per seed | collisions (mean ± CI) | time-outs (mean ± CI) | "
         "crossing time (s) | ratio to oracle |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        name = r["target"] + ("" if held.get(r["target"], True) else " (not held out)")
        L.append(f"| {name} | {r['order']} | {' / '.join(map(str, r['collisions']))} of {r['episodes']} | "
                 f"{_cell(r['collisions_mean_ci'], 1)} | {_cell(r['timeouts_mean_ci'], 1)} | "
                 f"{_cell(r['crossing_time_s_mean_ci'])} | {_cell(r['ratio_to_oracle_mean_ci'], 3)} |")
    if not oracle:
        return "\n".join(L + ["", "(no oracle runs: --no-oracle)"])
    L += ["", "| target | oracle collisions | oracle crossing time (s) |", "|---|---|---|"]
    for t, o in oracle.items():
        ct = [x for x in o["crossing_times_s"] if x]
        L.append(f"| {t} | {o['collisions']} of {o['episodes']} | {np.mean(ct):.2f} |" if ct else
                 f"| {t} | {o['collisions']} of {o['episodes']} | – |")
    return "\n".join(L)


def plot(rows: list[dict], orders: list[int], targets: list[str], path: Path) -> None:
    """Collisions per seed and the crossing-time ratio to the oracle against the order, one line per target."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    by = {(r["target"], r["order"]): r for r in rows}
    orders = [k for k in orders if any(r["order"] == k for r in rows)]
    for i, t in enumerate(targets):
        for ax, key in ((axes[0], "collisions_mean_ci"), (axes[1], "ratio_to_oracle_mean_ci")):
            m = np.array([by[(t, k)][key][0] for k in orders], dtype=float)
            ci = np.array([by[(t, k)][key][1] for k in orders], dtype=float)
            ax.errorbar(np.array(orders) + 0.04 * (i - len(targets) / 2), m, yerr=np.nan_to_num(ci), marker="o",
                        capsize=3, color=f"C{i}", label=t)
    axes[0].set_ylabel(f"collisions per {rows[0]['episodes']} scenarios")
    axes[1].set_ylabel("crossing time / oracle's")
    for ax in axes:
        ax.set_xlabel("ego ToM order")
        ax.set_xticks(orders)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("ToM order against target type (mean ± 95 % CI over seeds)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def run(orders: list[int], targets: list[str], out: str | Path, *, seeds: int = 3, episodes: int | None = None,
        n_eval: int = 100, n_train: int = 400, workers: int | None = None, progress: bool = True,
        resume: bool = False, collect: bool = False, oracle: bool = True) -> Path:
    """Train and evaluate every order over ``seeds`` seeds; write the report. Returns its path.

    ``resume``: ``out`` may hold an interrupted experiment; its finished (order, seed) jobs
    (:data:`RESULT_FILE`) are kept if their config and targets are the same. Jobs run orders
    1 and 2 first (the comparison of the goal), then the others. ``collect``: train nothing, write
    the report from the finished jobs in ``out`` (the report names the missing ones). ``oracle``:
    play the oracle for the crossing-time ratio (False: the ratio column is empty)."""
    import os

    from aseq_marl import runs as R
    from aseq_marl import tom_fit
    from aseq_marl.method.tom import MAX_ORDER
    from aseq_marl.model.config import ConfigError
    from aseq_marl.sweep import apply_args, run_jobs
    from envs.scenarios import dump_scenarios
    if not orders or len(set(orders)) != len(orders) or any(not 0 <= k <= MAX_ORDER for k in orders):
        raise ConfigError(f"--orders must be distinct integers in 0..{MAX_ORDER}, got {orders}")
    if not targets or len(set(targets)) != len(targets):
        raise ConfigError(f"--targets must be distinct and non-empty, got {targets}")
    if collect and not any((Path(out) / "runs" / f"order{k}_seed{s}" / RESULT_FILE).is_file()
                           for k in orders for s in range(seeds)):
        raise R.RunError(f"--collect: {str(out)!r} holds no finished tom-order job (runs/order<K>_seed<S>/"
                         f"{RESULT_FILE}) of these orders and seeds")
    t0 = time.time()
    train, evals, held = _target_suites(list(targets), n_train, n_eval)  # bad targets fail before --out is made
    out = R.prepare_out_dir(out, resume=resume)
    train_file = out / "train_suite.toml"
    R.atomic_write_text(train_file, dump_scenarios(train))
    cfgs = {k: order_config(k, episodes, str(train_file.resolve())) for k in orders}
    if any(k >= 1 for k in orders):
        tom_fit.default_model(cfg=cfgs[max(orders)].tom)  # fit (or load) the network once, before the workers
    first = [k for k in (1, 2) if k in orders]
    jobs = [("train", k, s, cfgs[k].to_dict(), str(out / "runs" / f"order{k}_seed{s}"), evals)
            for k in first + [k for k in orders if k not in first] for s in range(seeds)]
    missing = []
    if collect:
        missing = [f"order {j[1]} seed {j[2]}" for j in jobs if not (Path(j[4]) / RESULT_FILE).is_file()]
        jobs = [j for j in jobs if (Path(j[4]) / RESULT_FILE).is_file()]
    if oracle:
        jobs += [("oracle", name, suite, str(out / "oracle" / f"{name}.json")) for name, suite in evals.items()]
    workers = workers or os.cpu_count() or 1
    done = run_jobs([(_job, j) for j in jobs], apply_args, backend="local", workers=workers,
                    desc="tom-order" if progress else None)
    runs_ = [d for d in done if "order" in d]
    oracle_runs = {d["target"]: d for d in done if "target" in d}
    names = list(evals)
    rows = summarize(runs_, oracle_runs, list(orders), names)
    plot(rows, list(orders), names, out / "tom_order.png")
    seconds = time.time() - t0
    ep = cfgs[orders[0]].qlearning.episodes
    R.atomic_write_text(out / "results.json", json.dumps(_clean(
        {"orders": list(orders), "targets": names, "seeds": seeds, "episodes": ep, "n_eval": n_eval,
         "n_train": len(train), "held_out": held, "rows": rows, "runs": runs_, "oracle": oracle_runs,
         "missing": missing,
         "seconds": seconds, "workers": workers}), indent=2))
    L = ["# ToM order against target type", "",
         f"Each order trained {seeds} seeds × {ep} episodes on one mixed suite of {len(train)} scenarios "
         f"({', '.join(names)} in equal shares; `train_suite.toml`), then played greedily on {n_eval} held-out "
         f"scenarios per target (the same for every order and seed). Order 0 is case B, order k ≥ 1 is case C "
         f"with `tom.order = k`. Mean ± 95 % CI over seeds; wall time {seconds / 60:.1f} min on {workers} workers.",
         *([f"Not finished (left out of the table): {', '.join(missing)}."] if missing else []),
         "", table_markdown(rows, oracle_runs, held), "", "## Goal (issue 10), order 2 against order 1", "",
         *goal_check(rows), "", "![ToM order](tom_order.png)", "", "## Training", "",
         "| order | seed | train seconds | plateau episode | selected episode |", "|---|---|---|---|---|"]
    for r in sorted(runs_, key=lambda r: (r["order"], r["seed"])):
        L.append(f"| {r['order']} | {r['seed']} | {r['train_seconds']:.0f} | {r['plateau_episode']} | "
                 f"{r['selected_episode']} |")
    path = out / "report.md"
    R.atomic_write_text(path, "\n".join(L) + "\n")
    return path
