"""``aseq generalize``: the paper's generalization test (§IV) on the roundabout world.

ASEQ egos (ablation C by default; A and B on request) are trained at the
intersection and at the roundabout (:class:`envs.world.RoundaboutWorld`), over
several seeds, and all are played greedily at the roundabout; the ones trained
at the intersection are also played at the intersection, so the table shows
what changing the world costs. The oracle (the ego's best collision-free plan
against the target's realised trajectory) is a row in each world. Baseline run
directories (``aseq baselines train``) given with ``--baseline NAME=DIR`` are
evaluated the same way; the world a run was trained in is read from its own
config (``env.world.layout``), so a baseline trained with a roundabout config
shows up as such.

Evaluation suites (:func:`aseq_marl.compare.suites`, the comparison's, seeded
apart from training): the paper's cases and random suites of malicious,
lawful, aggressive and deceptive targets. A scenario means the same in both
worlds (distances and times to the conflict point, speeds, behaviour), so the
same suites serve both.

Training and evaluation go through the sweep layer's local process pool
(:func:`aseq_marl.sweep.run_jobs`): one job per training run (train, then
evaluate in both worlds), one per oracle or baseline evaluation.

The report (``report.md``, ``results.json``, ``speed_case_c_roundabout.png``)
gives, per row (framework, world trained in, world evaluated in), mean ± 95 %
CI over its seeds of each seed's mean over the random suites: collision rate,
time-out rate, crossing time, minimum speed, RMS jerk (comfort index), minimum
distance (collision-free episodes) and crossing time ÷ the oracle's (episodes
both cross); then the same for the paper's case C, and the ego's acceleration
at 0.5 s in case C (the paper: "ASEQ decelerates fastest at 0.5 s").
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from aseq_marl.experiments import fmt_mean_ci, run_suite, speed_figure
from aseq_marl.metrics import mean_ci
from aseq_marl.model.config import EnvConfig
from aseq_marl.model.files import atomic_write_text

WORLDS = ("intersection", "roundabout")
EVAL_WORLD = "roundabout"
PROBE_TIME_S = 0.5
"""the paper's claim is about the ego's deceleration at this time of case C (Fig. 15)"""


def env_config(layout: str) -> EnvConfig:
    """The default env config in world ``layout``."""
    base = EnvConfig()
    return base.replace(world=base.world.replace(layout=layout))


def _baseline_base(run_dir: Path) -> dict:
    """The ``config.base`` table of a baseline run's ``baseline.json``, verified
    (:func:`agents.baselines.common.read_meta`: an error naming the file, not a crash)."""
    from agents.baselines.common import BaselineCheckpointError, read_meta
    base = read_meta(run_dir).get("config", {})
    base = base.get("base", {}) if isinstance(base, dict) else None
    if not isinstance(base, dict) or not isinstance(base.get("env", {}), dict) \
            or not isinstance(base.get("env", {}).get("world", {}), dict):
        raise BaselineCheckpointError(f"{str(run_dir / 'baseline.json')!r}: its config.base.env.world is not a table")
    return base


def trained_layout(run_dir: str | Path) -> str:
    """The world a run directory was trained in (its config's ``env.world.layout``)."""
    p = Path(run_dir)
    if (p / "baseline.json").is_file():
        base = _baseline_base(p)
    else:
        from agents.aseq_agent import load_table
        _, cfg, _ = load_table(p)
        return cfg.env.world.layout
    return base.get("env", {}).get("world", {}).get("layout", "intersection")


def trained_world(spec: str | Path):
    """The :class:`aseq_marl.model.config.WorldConfig` a policy spec was trained in — an ASEQ run
    directory or checkpoint, or a baseline run — or None for anything else (scripted egos,
    the oracle): its vehicles (e.g. the ego's jerk-limited actuator) are part of what it learned."""
    from aseq_marl.model.config import WorldConfig
    p = Path(spec)
    if (p / "baseline.json").is_file():
        return WorldConfig.from_dict(_baseline_base(p).get("env", {}).get("world", {}), check_inert=False)
    if (p / "checkpoint.npz").is_file() or (p.suffix == ".npz" and p.is_file()):
        from agents.aseq_agent import load_table
        return load_table(p)[1].env.world
    return None


def _evaluate(spec: str, worlds: tuple[str, ...], sts: dict, seed: int) -> dict:
    """``{world: {suite: (metrics, case_c_log or None)}}`` of one policy."""
    out: dict = {}
    for world in worlds:
        out[world] = {}
        for sname, sc in sts.items():
            logs, metrics = run_suite(spec, sc, seed, env_config=env_config(world))
            case_c = next((lg for lg in logs if lg.scenario == "case_c"), None)
            out[world][sname] = (metrics, case_c)
    return out


def _train_job(ab: str, layout: str, seed: int, rdir: str, cfg_dict: dict, worlds: tuple[str, ...], sts: dict,
               eval_seed: int) -> dict:
    """One training run (in a worker process): train in ``layout``, then evaluate in ``worlds``."""
    from agents.aseq_agent import AgentConfig
    from aseq_marl.training import train
    res = train(AgentConfig.from_dict(cfg_dict, check_inert=False), seed=seed, out_dir=rdir, progress=False)
    return {"seconds": res.seconds, "eval": _evaluate(rdir, worlds, sts, eval_seed)}


def _job(kind: str, *args):
    return _train_job(*args) if kind == "train" else {"eval": _evaluate(*args)}


def _seed_means(metrics, oracle) -> dict:
    """One run's means over the episodes of a suite (or suites pooled)."""
    n = len(metrics)
    crossed = [m for m in metrics if m.crossing_time_s is not None]
    ratios = [m.crossing_time_s / o.crossing_time_s for m, o in zip(metrics, oracle)
              if m.crossing_time_s and o.crossing_time_s]

    def avg(vals):
        vals = [v for v in vals if v is not None and math.isfinite(v)]
        return float(np.mean(vals)) if vals else math.nan

    return {"episodes": n,
            "collision_rate": sum(m.collided for m in metrics) / max(n, 1),
            "timeout_rate": sum(m.crossing_time_s is None and not m.collided for m in metrics) / max(n, 1),
            "crossing_time_s": avg([m.crossing_time_s for m in crossed]),
            "min_speed_mps": avg([m.min_speed_mps for m in metrics]),
            "comfort_index": avg([m.comfort_index for m in metrics]),
            "min_distance_m": avg([m.min_distance_m for m in metrics if not m.collided]),
            "ratio_to_oracle": avg(ratios)}


def _probe(log, t_s: float = PROBE_TIME_S) -> dict:
    """The ego's acceleration (the step's action) and speed at ``t_s`` of an episode."""
    k = int(np.argmin(np.abs(log.time_s - t_s)))
    ego = log.vehicles["ego"]
    k1 = min(k + 1, len(log.time_s) - 1)  # the action taken at t_s is the acceleration recorded after it
    return {"accel_mps2": float(ego["accel"][k1]), "speed_mps": float(ego["speed"][k]),
            "min_speed_mps": float(np.nanmin(np.where(ego["alive"].astype(bool), ego["speed"], np.nan)))}


def generalize(out_dir: str | Path, *, episodes: int | None = None, seeds=(0, 1), ablations=("C",),
               baselines: dict[str, list[str]] | None = None, n_malicious: int = 100, n_other: int = 30,
               workers: int | None = None, eval_seed: int = 0, progress: bool = True) -> Path:
    """Train, evaluate and write the generalization report; returns the path of ``report.md``."""
    import os

    from agents.aseq_agent import AgentConfig
    from aseq_marl import tom_fit
    from aseq_marl.compare import suites
    from aseq_marl.sweep import apply_args, run_jobs
    # the baselines' worlds first: a bad run folder fails before anything is written or trained
    layouts = {name: [(str(d), trained_layout(d)) for d in dirs] for name, dirs in (baselines or {}).items()}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = AgentConfig()
    if episodes:
        base = base.replace(qlearning=base.qlearning.replace(episodes=episodes))
    tom_fit.default_model(cfg=base.tom)  # fit (or load) the ToM network once, before the workers need it
    sts = suites(n_malicious, n_other)
    rows: list[dict] = []  # one per (framework, trained world); jobs in the same order
    jobs: list[tuple] = []
    for ab in ablations:
        for layout in WORLDS:
            cfg = base.with_ablation(ab)
            cfg = cfg.replace(env=cfg.env.replace(world=cfg.env.world.replace(layout=layout)))
            worlds = WORLDS if layout == "intersection" else (EVAL_WORLD,)
            row = {"framework": f"ASEQ-{ab}", "trained": layout, "runs": []}
            for seed in seeds:
                rdir = str(out / f"train_{layout}_{ab}_seed{seed}")
                row["runs"].append(rdir)
                jobs.append((_job, ("train", ab, layout, seed, rdir, cfg.to_dict(), worlds, sts, eval_seed)))
            rows.append(row)
    for name, dirs in layouts.items():
        by_world: dict[str, list[str]] = {}
        for d, layout in dirs:
            by_world.setdefault(layout, []).append(d)
        for layout, ds in by_world.items():
            worlds = WORLDS if layout == "intersection" else (EVAL_WORLD,)
            rows.append({"framework": name, "trained": layout, "runs": ds})
            jobs += [(_job, ("eval", d, worlds, sts, eval_seed)) for d in ds]
    rows.append({"framework": "oracle", "trained": "-", "runs": ["oracle"]})
    jobs.append((_job, ("eval", "oracle", WORLDS, sts, eval_seed)))
    done = run_jobs(jobs, apply_args, backend="local", workers=workers or os.cpu_count() or 1,
                    desc="generalize: train+evaluate" if progress else None)
    it = iter(done)
    for row in rows:
        row["results"] = [next(it) for _ in row["runs"]]
    oracle = rows[-1]["results"][0]["eval"]
    return _write(out, rows, oracle, sts, n_malicious, n_other, seeds, base.qlearning.episodes)


def _row_stats(row: dict, world: str, oracle: dict, sts: dict) -> dict | None:
    """Per-seed means (random suites pooled; case C) and the probe of case C for one row in ``world``."""
    per_seed, case_c, probes, logs = [], [], [], []
    random_names = [s for s in sts if s != "paper"]
    for res in row["results"]:
        ev = res["eval"].get(world)
        if ev is None:
            return None
        pooled = [m for s in random_names for m in ev[s][0]]
        pooled_o = [m for s in random_names for m in oracle[world][s][0]]
        per_seed.append(_seed_means(pooled, pooled_o))
        paper, log_c = ev["paper"]
        i_c = next(i for i, m in enumerate(paper) if m.name == "case_c")
        case_c.append(_seed_means([paper[i_c]], [oracle[world]["paper"][0][i_c]]))
        probes.append(_probe(log_c))
        logs.append(log_c)
    per_behaviour = {s: [_seed_means(res["eval"][world][s][0], oracle[world][s][0]) for res in row["results"]]
                     for s in random_names}
    return {"random": per_seed, "case_c": case_c, "probe": probes, "logs": logs, "per_behaviour": per_behaviour}


KEYS = (("collision_rate", "collision rate", 100.0), ("timeout_rate", "time-outs", 100.0),
        ("crossing_time_s", "crossing time (s)", 1.0), ("min_speed_mps", "min speed (m/s)", 1.0),
        ("comfort_index", "RMS jerk (m/s³)", 1.0), ("min_distance_m", "min distance (m)", 1.0),
        ("ratio_to_oracle", "time ÷ oracle", 1.0))


def _cell(values: list[float], scale: float) -> str:
    mean, ci, _ = mean_ci([v * scale for v in values])
    text = fmt_mean_ci(mean, ci)
    return text + (" %" if scale == 100.0 and text != "n/a" else "")


def _write(out: Path, rows: list[dict], oracle: dict, sts: dict, n_malicious: int, n_other: int, seeds,
           episodes: int) -> Path:
    table, results, curves = [], [], {}
    for row in rows:
        for world in WORLDS:
            st = _row_stats(row, world, oracle, sts)
            if st is None:
                continue
            label = f"{row['framework']} ({row['trained']} → {world})" if row["trained"] != "-" else f"oracle ({world})"
            table.append((label, row, world, st))
            results.append({"framework": row["framework"], "trained": row["trained"], "evaluated": world,
                            "runs": row["runs"], "random": st["random"], "case_c": st["case_c"],
                            "per_behaviour": st["per_behaviour"], "case_c_at_0_5_s": st["probe"],
                            "train_seconds": [r.get("seconds") for r in row["results"]]})
            if world == EVAL_WORLD:
                curves[label] = st["logs"]
    speed_figure(out / "speed_case_c_roundabout.png", curves,
                  "Roundabout, case C: ego speed (paper Fig. 15); faint lines: other seeds")
    atomic_write_text(out / "results.json", json.dumps(results, indent=2, default=float))
    header = "| row | seeds | " + " | ".join(k[1] for k in KEYS) + " |"
    rule = "|---|---|" + "---|" * len(KEYS)
    behav = [s for s in sts if s != "paper"]
    L = ["# Generalization test: the roundabout (paper §IV)", "",
         f"ASEQ trained for {episodes} episodes per run over seeds {list(seeds)} in each world; every row played "
         "greedily on the same scenarios (a scenario means the same in both worlds). Rows read "
         "*framework (trained in → evaluated in)*. Cells: mean ± 95 % CI over the row's seeds of each seed's "
         "mean; minimum distance over collision-free episodes; time ÷ oracle over episodes both cross.", "",
         f"## Random suites ({n_malicious} malicious + {n_other} each of "
         f"{', '.join(s for s in behav if s != 'malicious')}, pooled)", "", header, rule]
    for label, row, _world, st in table:
        L.append(f"| {label} | {len(row['runs'])} | " + " | ".join(_cell([r[k] for r in st["random"]], sc)
                                                                   for k, _, sc in KEYS) + " |")
    L += ["", "Collision rate / time-out rate per target behaviour:", "",
          "| row | " + " | ".join(behav) + " |", "|---|" + "---|" * len(behav)]
    for label, _row, _world, st in table:
        L.append(f"| {label} | " + " | ".join(
            f"{_cell([r['collision_rate'] for r in st['per_behaviour'][s]], 100.0)} / "
            f"{_cell([r['timeout_rate'] for r in st['per_behaviour'][s]], 100.0)}" for s in behav) + " |")
    L += ["", "## The paper's case C", "", header + " accel at 0.5 s (m/s²) | speed at 0.5 s |",
          rule + "---|---|"]
    for label, row, _world, st in table:
        L.append(f"| {label} | {len(row['runs'])} | " + " | ".join(_cell([r[k] for r in st["case_c"]], sc)
                                                                   for k, _, sc in KEYS)
                 + f" | {_cell([p['accel_mps2'] for p in st['probe']], 1.0)} | "
                 f"{_cell([p['speed_mps'] for p in st['probe']], 1.0)} |")
    L += ["", _claim(table), "", "![Roundabout case C speed](speed_case_c_roundabout.png)", "",
          "Runs: " + "; ".join(f"{row['framework']} ({row['trained']}): {', '.join(row['runs'])}" for row in rows), ""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(L))
    return path


def _claim(table) -> str:
    """What the data say about "ASEQ decelerates fastest at 0.5 s" (paper §IV) on the roundabout."""
    at_rb = [(label, [p["accel_mps2"] for p in st["probe"]])
             for label, row, world, st in table if world == EVAL_WORLD]
    if not at_rb:
        return ""
    learned = [(lab, a) for lab, a in at_rb if not lab.startswith("oracle")]
    listing = "; ".join(f"{lab}: {float(np.mean(a)):+.2f} (seeds: {', '.join(f'{x:+g}' for x in a)})"
                        for lab, a in at_rb)
    text = (f"**The paper's claim** (\"ASEQ decelerates fastest at 0.5 s\"): at the roundabout in case C the "
            f"ego's acceleration at 0.5 s (m/s², mean and per seed) is {listing}.")
    if learned:
        hardest = min(learned, key=lambda x: float(np.mean(x[1])))
        text += (f" The hardest mean braking at 0.5 s is {hardest[0]}'s" +
                 (", but no row brakes on average." if float(np.mean(hardest[1])) >= 0 else "."))
    return text + " Braking hardest early is not by itself better: see the collision and time-out rates above."
