"""Experiments: evaluation of any policy, and the paper's reproduction (``aseq reproduce``).

:func:`evaluate_policy` plays a policy — a run directory written by
``aseq train``, a checkpoint, ``oracle`` or a scripted ego name — on a
scenario suite and writes per-scenario metrics plus a summary, with the
crossing time as a ratio to the oracle's on the same scenarios.

:func:`reproduce` trains cases A, B and C over several seeds, evaluates
them on the paper's cases A–D, and the full ASEQ on seeded random suites of
every target behaviour, drawn like training's and a little wider
(:func:`wide_suites`), and writes ``logs/<run>/report.md`` with figures, a
table setting our numbers beside the paper's claims, and each headline's
variation over seeds.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from aseq_marl.episode import EpisodeLog, run_episode
from aseq_marl.metrics import episode_metrics, mean_ci, summarize
from aseq_marl.model.files import create_stream, save_figure
from envs import scenarios as S
from envs.intersection import IntersectionEnv
from envs.scenarios import EVAL_SUITE_SEED, load_scenarios, random_suite, wide_suite


def builtin_policies() -> tuple[str, ...]:
    """The names a ``--policy`` resolves without a file: ``oracle`` and the scripted egos."""
    from agents.scripted import EGO_POLICIES
    return ("oracle", *sorted(EGO_POLICIES))


def check_name_clash(spec: str) -> None:
    """A ``--policy`` that is both a built-in name and an existing path is ambiguous: a
    :class:`ValueError` naming both and how to pick one (``./NAME`` is the path)."""
    import os
    if spec in builtin_policies() and os.path.lexists(spec):
        raise ValueError(f"policy {spec!r} is both the built-in policy {spec!r} and the path {os.path.abspath(spec)!r}: "
                         f"write ./{spec} for the path, or run from a folder without an entry {spec!r} for the built-in")


def run_folder_kind(p: Path) -> str:
    """What a policy folder holds: ``"baseline"`` (``baseline.json``) or ``"aseq"``; a folder
    with both a baseline run and ``checkpoint.npz`` is ambiguous (an error naming both)."""
    from aseq_marl.runs import RunError
    baseline, table = (p / "baseline.json").is_file(), (p / "checkpoint.npz").is_file()
    if baseline and table:
        raise RunError(f"policy {str(p)!r} holds both a baseline run (baseline.json) and an ASEQ checkpoint "
                       f"(checkpoint.npz): it is unclear which to play; retrain it into a new folder")
    return "baseline" if baseline else "aseq"


def make_policy(spec: str, env: IntersectionEnv):
    """Resolve a policy spec: a run dir / checkpoint path, ``oracle``, or a scripted ego name
    (a name that is also an existing path is an error, :func:`check_name_clash`)."""
    from agents.oracle import OraclePolicy
    from agents.scripted import EGO_POLICIES, make_ego_policy
    check_name_clash(spec)
    if spec == "oracle":
        return OraclePolicy(env)
    if spec in EGO_POLICIES:
        return make_ego_policy(spec, env.accelerations("ego"))
    p = Path(spec)
    if p.exists():
        if p.is_dir() and run_folder_kind(p) == "baseline":  # a torchrl baseline's run (agents.baselines)
            from agents.baselines.common import load_policy as load_baseline
            return load_baseline(p, env)
        from aseq_marl.training import load_policy
        return load_policy(p, env)
    raise ValueError(f"unknown policy {spec!r}: not a run directory or checkpoint, and not one of "
                     f"oracle, {', '.join(sorted(EGO_POLICIES))}")


def check_policy_spec(spec: str) -> str | None:
    """Check a ``--policy`` before work starts; a note to show (or None).

    A built-in name that is also a path is an error (:func:`check_name_clash`). A folder
    must hold a checkpoint (``checkpoint.npz``) or be a baseline run of
    ``aseq baselines train`` (``baseline.json``, checked by
    :func:`agents.baselines.common.read_meta`), not both; one without ``train_summary.json`` is an
    unfinished run (killed, or still training): it is evaluated with the table selected so
    far, and the note says so."""
    check_name_clash(spec)
    p = Path(spec)
    if not p.is_dir():
        return None
    from aseq_marl.runs import RunError, read_json
    if run_folder_kind(p) == "baseline":
        from agents.baselines.common import read_meta
        read_meta(p)
        return None
    if not (p / "checkpoint.npz").is_file():
        raise RunError(f"--policy {spec!r} is a folder without checkpoint.npz or baseline.json: not a run folder "
                       f"of 'aseq train' or 'aseq baselines train'")
    if not (p / "train_summary.json").is_file():
        from agents.aseq import load_checkpoint
        _, meta = load_checkpoint(p / "checkpoint.npz")
        total = (meta.get("config") or {}).get("qlearning", {}).get("episodes", "?")
        return (f"{spec!r} has no train_summary.json: an unfinished run, evaluated with its table after "
                f"{meta.get('episodes_done', '?')} of {total} episodes")
    if read_json(p / "train_summary.json") is None:
        raise RunError(f"--policy {spec!r}: train_summary.json is not valid JSON")
    return None


def _record(log: EpisodeLog, env, directory: Path | None) -> str | None:
    if directory is None:
        return None
    from aseq_marl.recording import record_episode
    from aseq_marl.recording.recorder import recording_path
    path = recording_path(directory, log.scenario)  # refuses names that leave the folder
    directory.mkdir(parents=True, exist_ok=True)
    # a folder of episodes shares one blueprint file per layout (a quarter of a short episode's cost)
    return str(record_episode(log, env.world, path, blueprint="shared",
                              accelerations={a: env.accelerations(a) for a in ("ego", "target")}))


def run_suite(policy_spec: str, scenarios, seed: int = 0, record_dir: Path | None = None, faults=None,
              on_episode=None, progress: str | None = None, env_config=None, compensate: bool = False,
              filtered: bool = False):
    """Logs and metrics of ``policy_spec`` on every scenario.

    ``env_config`` (an :class:`aseq_marl.model.config.EnvConfig`; default the
    default one) is the env it plays in, e.g. ``world.layout = "roundabout"``.
    ``faults`` (an :class:`envs.faults.FaultConfig`) wraps the env in the
    ego's sensing/actuation faults; ``compensate`` lets the ego predict its
    latency and action delay away (:class:`agents.predictor.DelayCompensated`;
    not the oracle, which reads the true state); ``filtered`` lets it read a Kalman
    filter's estimate of the noisy observation (:class:`agents.estimator.KalmanFiltered`,
    the noise std the fault's; with ``compensate`` the prediction starts from the
    estimate; not the oracle either); ``on_episode(metrics)`` is
    called as each episode finishes; ``progress`` is a progress-bar label (None: no bar).
    """
    from agents.registry import check_scenarios
    from envs.faults import apply_faults
    env = apply_faults(IntersectionEnv(scenarios=scenarios, config=env_config), faults)
    check_scenarios(getattr(env, "unwrapped", env).scenarios)
    policy = make_policy(policy_spec, env)
    if compensate and faults is not None and policy_spec != "oracle":
        from agents.predictor import DelayCompensated
        policy = DelayCompensated.for_faults(policy, env, faults)
    if filtered and faults is not None and policy_spec != "oracle":
        from agents.estimator import KalmanFiltered
        policy = KalmanFiltered.for_faults(policy, env, faults)
    logs, metrics = [], []
    bar = None
    if progress is not None:
        from tqdm import tqdm
        bar = tqdm(total=len(env.scenarios), desc=progress, unit="scenario", leave=False)
    for sc in env.scenarios:
        log = run_episode(env, {"ego": policy}, seed=seed, scenario=sc.name)
        _record(log, env, record_dir)
        logs.append(log)
        metrics.append(episode_metrics(log))
        if on_episode is not None:
            on_episode(metrics[-1])
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return logs, metrics


def episode_lines_path(out: str | Path) -> Path:
    """Where :func:`evaluate_policy` streams per-episode JSON lines for the result file ``out``."""
    out = Path(out)
    return out.with_name(out.stem + ".episodes.jsonl") if out.suffix == ".jsonl" else out.with_suffix(".jsonl")


class LineLog:
    """A JSON-lines file written one whole line at a time, opened at the first line: a line that
    cannot be written in full (a full disk, ``ENOSPC``; a quota, ``EDQUOT``) is cut off again, so
    the file holds whole lines only, and the ``OSError`` names the file."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.size = 0
        """bytes of the whole lines written"""
        self._f = None

    def write(self, obj) -> None:
        data = (json.dumps(obj) + "\n").encode()
        try:
            if self._f is None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._f = create_stream(self.path, binary=True)  # created afresh, never through a link
            view = memoryview(data)
            while view:
                view = view[self._f.write(view):]
        except OSError as exc:
            if self._f is not None:
                with contextlib.suppress(OSError):
                    os.ftruncate(self._f.fileno(), self.size)
                    os.lseek(self._f.fileno(), self.size, os.SEEK_SET)
            if exc.filename is None:
                exc.filename = str(self.path)
            raise
        self.size += len(data)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


def evaluate_policy(policy: str, scenarios="paper", out: str | Path | None = None, record_dir=None,
                    seed: int = 0, oracle_ratio: bool = True, faults=None, progress: bool = False,
                    env_config=None, compensate: bool = False, filtered: bool = False) -> dict:
    """Evaluate and (optionally) write ``out`` JSON: ``{"scenarios": [...], "summary": {...}}``.

    With ``out``, each episode's metrics are appended to
    :func:`episode_lines_path` (``out`` with suffix ``.jsonl``) as it finishes (one JSON object per line, with ``"policy"``:
    the evaluated policy, then ``"oracle"`` for the reference runs; the file is created afresh at the first
    finished episode, never through a link: :func:`aseq_marl.model.files.create_stream`); ``out``
    itself is written at the end, atomically. Which paths may be written is the caller's check
    (:mod:`aseq_marl.outputs`, as ``aseq eval`` does before any work). ``faults`` (an :class:`envs.faults.FaultConfig`)
    applies to the evaluated policy; the oracle reference of the crossing-time
    ratio always runs fault-free (it is the ideal); ``compensate``, ``filtered``: see
    :func:`run_suite`. ``progress`` shows a bar.
    ``env_config`` is the env of every run (e.g. the roundabout world), see :func:`run_suite`.
    """
    suite = load_scenarios(scenarios) if isinstance(scenarios, (str, Path)) else list(scenarios)
    # the .jsonl file, opened at the first finished episode: a policy that fails to load leaves none
    lines = [LineLog(episode_lines_path(out))] if out is not None else []

    def writer(name):
        if out is None:
            return None

        def emit(m):
            lines[0].write({"policy": name, **m.to_dict()})
        return emit

    try:
        _, metrics = run_suite(policy, suite, seed, Path(record_dir) if record_dir else None, faults=faults,
                               on_episode=writer(policy), progress=policy if progress else None,
                               env_config=env_config, compensate=compensate, filtered=filtered)
        rows = [m.to_dict() for m in metrics]
        summary = summarize(metrics)
        if oracle_ratio and policy != "oracle":
            _, om = run_suite("oracle", suite, seed, on_episode=writer("oracle"),
                              progress="oracle" if progress else None, env_config=env_config)
            ratios = [m.crossing_time_s / o.crossing_time_s for m, o in zip(metrics, om)
                      if m.crossing_time_s and o.crossing_time_s]
            for row, o in zip(rows, om):
                row["oracle_crossing_time_s"] = o.crossing_time_s
                # the oracle crossed without a collision: a collision of the policy there was avoidable
                row["avoidable"] = o.crossing_time_s is not None and not o.collided
            mean, ci, n = mean_ci(ratios)
            summary["crossing_time_ratio_to_oracle"] = {"mean": mean, "ci95": ci, "n": n}
            summary["avoidable_collisions"] = sum(r["collided"] and r["avoidable"] for r in rows)
    finally:
        for f in lines:
            f.close()
    result = {"policy": policy, "scenarios": rows, "summary": summary}
    if env_config is not None:
        result["world"] = env_config.world.layout
    if faults is not None and faults.active:
        result["faults"] = faults.to_dict()
        result["compensated"] = bool(compensate)
        result["filtered"] = bool(filtered)
    if out is not None:
        from aseq_marl.runs import atomic_write_text
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(out), json.dumps(result, indent=2))
    return result


def recorder_callback(directory: Path, every: int, cfg, seed: int):
    """``on_episode`` hook for :func:`aseq_marl.training.train`: every ``every``
    episodes, replay the current greedy policy on the episode's scenario and record it."""
    from agents.aseq_agent import ASEQPolicy

    def hook(ep: int, learner) -> None:
        if (ep + 1) % every:
            return
        env = IntersectionEnv(scenarios=[learner.env.scenario], config=cfg.env)
        pol = ASEQPolicy(cfg, learner.table.q.copy(), env, tom_model=learner.tom_model)
        log = run_episode(env, {"ego": pol}, seed=seed)
        log.scenario = f"episode_{ep + 1:06d}_{log.scenario}"
        _record(log, env, directory)

    return hook


# ----------------------------------------------------------------------------
# the paper's reproduction
# ----------------------------------------------------------------------------

PAPER_TABLE = {  # SPEC §7, the paper's comparative table (Prescan/Simulink)
    "DQN": (7.208, 0.275, 3.728, "7.938"), "PG": (7.198, 2.603, 6.848, "4.647"),
    "A3C": (7.398, 1.658, 5.246, "6.824"), "PPO": (6.217, 4.182, 2.078, "Hit"),
    "ASEQ": (6.497, 2.306, 2.852, "5.672"),
}


def fmt_mean_ci(mean, ci, digits=2):
    """A report cell ``mean ± ci`` ("n/a" without a mean, the mean alone without a CI); shared by
    the reproduce, compare and generalize reports."""
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    if ci is None or (isinstance(ci, float) and math.isnan(ci)):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {ci:.{digits}f}"


def _stat(metrics, key):
    vals = [getattr(m, key) for m in metrics if not (key == "min_distance_m" and m.collided)]
    return mean_ci(vals)


def speed_figure(path: Path, curves: dict[str, list[EpisodeLog]], title: str, distance: bool = False):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    for k, (label, logs) in enumerate(curves.items()):
        for i, log in enumerate(logs):
            alive = log.vehicles["ego"]["alive"].astype(bool)
            y = log.distance() if distance else np.where(alive, log.vehicles["ego"]["speed"], np.nan)
            ax.plot(log.time_s, y, color=f"C{k}", alpha=0.9 if i == 0 else 0.35, lw=1.6 if i == 0 else 0.8,
                    label=label if i == 0 else None)
            if log.collided:
                ax.plot([log.collision_time_s], [y[~np.isnan(y)][-1]], "x", color=f"C{k}", ms=9)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance between vehicles (m)" if distance else "ego speed (m/s)")
    ax.set_xlim(0, 8)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _decision_figure(path: Path, run_dir: Path, t_s: float = 1.5) -> dict:
    """'Action space and decision state shift at 1.5 s' (paper Fig. 9) for case C."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from aseq_marl.training import load_policy
    env = IntersectionEnv(scenarios="paper")
    pol = load_policy(run_dir, env)
    log = run_episode(env, {"ego": pol}, scenario="case_c")
    k = int(round(t_s / env.config.world.dt_s))
    k = min(k, log.steps - 1)
    d = {key.split("/", 1)[1]: col[k] for key, col in log.extras.items() if key.startswith("ego/")}
    acc = np.array(env.accelerations("ego"))
    A = d.get("payoff_ego")
    ego = log.vehicles["ego"]
    v0, s0 = ego["speed"][k], ego["s"][k]
    from aseq_marl.model.ops import ARRAY
    from envs.kinematics import advance
    ds, v1 = advance(v0, acc, env.config.world.dt_s, env.config.world.ego.max_speed_mps, ARRAY)
    j = log.actions["target"][k]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
    axes[0].bar(acc, v1, color="C0")
    axes[0].axhline(v0, color="k", lw=0.8, ls="--", label=f"speed at {t_s} s: {v0:.1f} m/s")
    axes[0].set_xlabel("ego acceleration (m/s²)")
    axes[0].set_ylabel("speed after the step (m/s)")
    axes[0].legend(fontsize=7)
    from envs.kinematics import VehicleState
    tv = log.vehicles["target"]
    pre_e = VehicleState(ego["s"][k], ego["speed"][k], ego["accel"][k])
    pre_t = VehicleState(tv["s"][k], tv["speed"][k], tv["accel"][k])
    p_mal = float(d.get("p_malicious", 0.0))
    R = [pol.learner.reward.step(pre_e, pre_t, (i, int(j)), p_mal).R for i in range(len(acc))]
    axes[1].bar(acc, R, color="C1", label="ASEQ reward R (eq19)")
    if A is not None:
        axes[1].plot(acc, A[:, j], "k.-", lw=0.8, label="ego payoff U")
    axes[1].set_ylabel("value for the target's actual move")
    axes[1].legend(fontsize=7)
    axes[1].set_xlabel("ego acceleration (m/s²)")
    q = d.get("q_values")
    if q is not None:
        axes[2].bar(acc, q, color=["C3" if i == int(np.argmax(q)) else "C2" for i in range(len(q))])
        axes[2].set_ylabel("Q value (chosen in red)")
    axes[2].set_xlabel("ego acceleration (m/s²)")
    x, y, _ = env.world.pose("ego", s0)
    fig.suptitle(f"Case C, decision at t = {t_s} s: ego at ({x:.1f}, {y:.1f}) m, {v0:.1f} m/s, "
                 f"P(malicious) = {d.get('p_malicious', float('nan')):.2f}")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return {"speed": float(v0), "x": float(x), "y": float(y), "chosen_accel": float(acc[int(np.argmax(q))]) if q is not None else None}


def _train_and_eval(ab: str, seed: int, rdir: str, cfg_dict: dict, suites: dict | None = None) -> dict:
    """One reproduction job (runs in a worker process): train, then evaluate on the paper cases
    and on each of ``suites`` (name -> scenarios; the full ASEQ's random and behaviour suites)."""
    from agents.aseq_agent import AgentConfig
    from aseq_marl.training import train
    cfg = AgentConfig.from_dict(cfg_dict, check_inert=False)  # a job: the dict of a config built here
    res = train(cfg, seed=seed, out_dir=rdir, progress=False)
    logs, metrics = run_suite(rdir, load_scenarios("paper"), seed=seed)
    return {"ablation": ab, "seed": seed, "dir": Path(rdir), "paper_logs": logs, "paper_metrics": metrics,
            "seconds": res.seconds, "plateau": res.plateau_episode, "selected": res.selected_episode,
            "suites": {name: run_suite(rdir, sc)[1] for name, sc in (suites or {}).items()}}


def _reproduce_job(kind: str, *args):
    """A job of :func:`reproduce`'s single pool: ``("train", ...)`` or ``("suite", policy, scenarios)``."""
    return _train_and_eval(*args) if kind == "train" else _suite_metrics(*args)


def _suite_metrics(policy: str, scenarios) -> list:
    return run_suite(policy, scenarios)[1]


def _pool_map(fn, jobs: list[tuple], workers: int, desc: str) -> list:
    """Run ``fn(*job)`` for every job through the sweep layer's local pool (inline for 1 worker),
    with a progress bar; results in job order."""
    from aseq_marl.sweep import apply_args, run_jobs
    return run_jobs([(fn, j) for j in jobs], apply_args, backend="local", workers=workers, desc=desc)


def reproduce(out_root: str | Path = "logs", seeds: int = 3, episodes: int | None = None,
              random_eval: int = 200, quick: bool = False, workers: int | None = None,
              wide_eval: int = 300) -> Path:
    """Train A, B, C over ``seeds`` seeds, evaluate, write the report. Returns the report path.

    Training runs are independent and go to a local process pool of ``workers``
    processes (default: the number of CPU cores). The full ASEQ (case C) is also
    evaluated on suites training and model selection never saw: ``random_eval``
    random malicious scenarios and ``min(random_eval, 100)`` of each other behaviour
    from the training distribution (:func:`behaviour_suites`), and ``wide_eval``
    malicious and ``min(wide_eval, 100)`` of each other behaviour drawn wider than
    training (:func:`wide_suites`; 0: none). The oracle plays the two malicious
    suites, for the crossing-time ratio.
    """
    import os

    from agents.aseq_agent import AgentConfig
    from aseq_marl import tom_fit
    from aseq_marl.runs import atomic_write_text, environment_info
    t_start, c_start = time.time(), _cpu_seconds()
    run = Path(out_root) / f"intersection__aseq__reproduce__{int(t_start)}"
    run.mkdir(parents=True, exist_ok=True)
    base = AgentConfig()
    if quick:
        episodes = episodes or 300
        random_eval = min(random_eval, 20)
        wide_eval = min(wide_eval, 20)
        seeds = min(seeds, 2)
    if episodes:
        base = base.replace(qlearning=base.qlearning.replace(episodes=episodes))
    workers = workers or os.cpu_count() or 1
    tom_fit.default_model(cfg=base.tom)  # fit (or load) the ToM network once, before the workers need it
    paper = load_scenarios("paper")
    rand = random_suite(random_eval, EVAL_SUITE_SEED, prefix="eval")
    others = behaviour_suites(min(random_eval, 100))
    wide = wide_suites(wide_eval, min(wide_eval, 100)) if wide_eval else {}
    c_suites = {"random": rand, **others, **{f"wide_{b}": sc for b, sc in wide.items()}}
    cfg_out = {"base_agent_config": base.to_dict(), "seeds": seeds, "random_eval": random_eval,
               "wide_eval": wide_eval, "quick": quick, "workers": workers, "environment": environment_info()}
    atomic_write_text(run / "config.json", json.dumps(cfg_out, indent=2))
    # one pool, no barrier between training and evaluation: the full ASEQ's runs (which also
    # evaluate on the random, behaviour and wide suites) first, the oracle's suites last, to fill
    # the slot the odd training job leaves free
    jobs = [("train", ab, seed, str(run / f"train_{ab}_seed{seed}"), base.with_ablation(ab).to_dict(),
             c_suites if ab == "C" else None)
            for ab in ("C", "B", "A") for seed in range(seeds)]
    oracle_suites = {"random": rand, "paper": paper, **({"wide_malicious": wide["malicious"]} if wide else {})}
    jobs += [("suite", "oracle", sc) for sc in oracle_suites.values()]
    done = _pool_map(_reproduce_job, jobs, workers, "train+evaluate")
    k = len(oracle_suites)
    oracle = dict(zip(oracle_suites, done[-k:]))
    results: dict[str, dict] = {ab: {"cfg": base.with_ablation(ab), "runs": []} for ab in ("A", "B", "C")}
    for r in sorted(done[:-k], key=lambda r: ("ABC".index(r["ablation"]), r["seed"])):
        results[r["ablation"]]["runs"].append(r)
    c_runs = results["C"]["runs"]
    rand_metrics = [r["suites"]["random"] for r in c_runs]
    behaviour_metrics = {b: [r["suites"][b] for r in c_runs] for b in others}
    suite_metrics = {name: [r["suites"][name] for r in c_runs] for name in c_suites}
    figs = _write_figures(run, results)
    report = _write_report(run, results, rand_metrics, oracle["random"], oracle["paper"], figs, time.time() - t_start,
                           behaviour_metrics, suite_metrics=suite_metrics, oracle=oracle,
                           cpu_seconds=_cpu_seconds() - c_start)
    return report


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its finished (waited-for) children, e.g. the pool's workers."""
    import resource
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


WIDE_SUITE_SEEDS = {"malicious": 31, "lawful": 37, "aggressive": 41, "deceptive": 43}
"""Seeds of the wide suites (:func:`envs.scenarios.wide_suite`): beyond the training
distribution, apart from every training, validation and evaluation seed."""


def wide_suites(n_malicious: int, n_other: int) -> dict[str, list]:
    """One seeded wide suite per behaviour of :data:`WIDE_SUITE_SEEDS`: ``n_malicious``
    malicious scenarios, ``n_other`` of each other behaviour (``aseq eval --scenarios
    wide:N:SEED:BEHAVIOUR`` gives the same scenarios)."""
    return {b: wide_suite(n_malicious if b == "malicious" else n_other, seed, behaviors={b: 1.0},
                          prefix=f"wide_{b[:3]}") for b, seed in WIDE_SUITE_SEEDS.items()}


BEHAVIOUR_SUITE_SEEDS = {"lawful": 17, "aggressive": 11, "deceptive": 13}
"""Seeds of the single-behaviour suites the report tests the full ASEQ on (beyond the
training mix of malicious and lawful targets)."""


def behaviour_suites(n: int) -> dict[str, list]:
    """One seeded random suite of ``n`` scenarios per target behaviour of
    :data:`BEHAVIOUR_SUITE_SEEDS` (same speeds and arrival gaps as the malicious suite)."""
    return {b: random_suite(n, seed, behaviors={b: 1.0}, prefix=b[:3]) for b, seed in BEHAVIOUR_SUITE_SEEDS.items()}


def _by_name(metrics, name):
    return [m for m in metrics if m.name == name]


def _write_figures(run: Path, results) -> dict:
    figs = {}
    for case, ab in (("case_a", "A"), ("case_b", "B"), ("case_c", "C")):
        logs = [l for r in results[ab]["runs"] for l in r["paper_logs"] if l.scenario == case]
        f = run / f"speed_{case}.png"
        speed_figure(f, {f"case {ab} (seeds)": logs}, f"Case {ab}: ego speed (target 13.2 m/s, malicious)")
        figs[case] = f.name
    d_logs = {sc: [l for r in results["C"]["runs"] for l in r["paper_logs"] if l.scenario == sc]
              for sc in ("case_d_25", "case_d_50")}
    speed_figure(run / "speed_case_d.png", {"target 15 m/s (+25 %)": d_logs["case_d_25"],
                                              "target 18 m/s (+50 %)": d_logs["case_d_50"]}, "Case D: ego speed")
    speed_figure(run / "distance_case_d.png", {"target 15 m/s": d_logs["case_d_25"], "target 18 m/s": d_logs["case_d_50"]},
                  "Case D: distance between the vehicles", distance=True)
    figs["case_d"], figs["distance_d"] = "speed_case_d.png", "distance_case_d.png"
    abc = {f"case {ab}": [l for l in results[ab]["runs"][0]["paper_logs"] if l.scenario == "case_c"] for ab in "ABC"}
    speed_figure(run / "speed_ablations.png", abc, "Ablations on the same initial condition (seed 0)")
    figs["ablations"] = "speed_ablations.png"
    import shutil
    shutil.copy(results["C"]["runs"][0]["dir"] / "learning_curve.png", run / "learning_curve_C.png")
    figs["learning"] = "learning_curve_C.png"
    figs["decision_info"] = _decision_figure(run / "decision_1p5s.png", results["C"]["runs"][0]["dir"])
    figs["decision"] = "decision_1p5s.png"
    return figs


def _ratios(metrics, oracle_metrics) -> list[float]:
    """Crossing time / the oracle's, scenario by scenario, where both crossed."""
    return [m.crossing_time_s / o.crossing_time_s for m, o in zip(metrics, oracle_metrics)
            if m.crossing_time_s and o.crossing_time_s]


def _over_seeds(values, digits=3) -> str:
    """Per-seed values as ``mean ± CI [min–max]`` (CI over seeds)."""
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return "n/a"
    mean, ci, _ = mean_ci(vals)
    return f"{fmt_mean_ci(mean, ci, digits)} [{min(vals):.{digits}f}–{max(vals):.{digits}f}]"


def _pct(metrics, key, q) -> float:
    vals = [getattr(m, key) for m in metrics]
    return float(np.percentile(vals, q)) if vals else math.nan


def _suite_section(suite_metrics: dict, oracle: dict) -> list[str]:
    """The full ASEQ on every evaluation suite: safety, crossing ratio and comfort, per seed."""
    L = ["## Safety, time and comfort per suite (full ASEQ, case C, greedy)", "",
         "Suites neither training nor model selection saw. *training*: drawn like the training suite "
         f"(targets {S.TARGET_SPEED_RANGE_MPS[0]:g}–{S.TARGET_SPEED_RANGE_MPS[1]:g} m/s, arrival gaps "
         f"±{S.ARRIVAL_GAP_RANGE_S[1]:g} s, the ego {S.EGO_TIME_TO_CONFLICT_RANGE_S[0]:g}–"
         f"{S.EGO_TIME_TO_CONFLICT_RANGE_S[1]:g} s from the conflict point, 12 s episodes); *wide*: a little "
         f"beyond it (targets {S.WIDE_TARGET_SPEED_RANGE_MPS[0]:g}–{S.WIDE_TARGET_SPEED_RANGE_MPS[1]:g} m/s, gaps "
         f"±{S.WIDE_ARRIVAL_GAP_RANGE_S[1]:g} s, the ego {S.WIDE_EGO_TIME_TO_CONFLICT_RANGE_S[0]:g}–"
         f"{S.WIDE_EGO_TIME_TO_CONFLICT_RANGE_S[1]:g} s away, {S.WIDE_DURATION_S:g} s episodes; `aseq eval "
         "--scenarios wide:N:SEED:BEHAVIOUR`). Ego speeds 8–12 m/s in both. Collisions, time-outs and "
         "crossing ratios are given per seed (s0 / s1 / ...), then over seeds as mean ± 95 % CI [min–max]; "
         "the ratio is the mean over scenarios of crossing time / the oracle's (where both crossed), the median "
         "over all seeds' scenarios beside it. Comfort: "
         "RMS jerk (the comfort index) median and 95th percentile over all seeds' episodes, with the per-seed "
         "medians' range; mean |jerk| median; peak acceleration change per step (dt = 0.1 s) median / max.", "",
         "| suite | target | scenarios | collisions | time-outs | crossing / oracle per seed | over seeds | "
         "RMS jerk median [seeds] / p95 (m/s³) | mean abs jerk (m/s³) | peak Δa (m/s² per step) |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for name, per_seed in suite_metrics.items():
        wide = name.startswith("wide_")
        behaviour = name[5:] if wide else ("malicious" if name == "random" else name)
        pooled = [m for ms in per_seed for m in ms]
        if not pooled:
            continue
        colls = " / ".join(str(sum(m.collided for m in ms)) for ms in per_seed)
        outs = " / ".join(str(sum(m.crossing_time_s is None and not m.collided for m in ms)) for ms in per_seed)
        om = oracle.get(name if wide else ("random" if name == "random" else None))
        if om is not None:
            r = [float(np.mean(x)) if x else math.nan for x in (_ratios(ms, om) for ms in per_seed)]
            per, over = " / ".join("n/a" if math.isnan(v) else f"{v:.3f}" for v in r), _over_seeds(r)
            pooled_r = [x for ms in per_seed for x in _ratios(ms, om)]
            over += f"; median {np.median(pooled_r):.3f}" if pooled_r else ""
        else:
            per, over = "– (no oracle run)", "–"
        med = [float(np.median([m.comfort_index for m in ms])) for ms in per_seed if ms]
        L.append(f"| {'wide' if wide else 'training'} | {behaviour} | {len(per_seed[0])} | {colls} | {outs} | {per} | "
                 f"{over} | {_pct(pooled, 'comfort_index', 50):.1f} [{min(med):.1f}–{max(med):.1f}] / "
                 f"{_pct(pooled, 'comfort_index', 95):.1f} | {_pct(pooled, 'mean_abs_jerk_mps3', 50):.1f} | "
                 f"{_pct(pooled, 'peak_accel_change_mps2', 50):.2f} / {max(m.peak_accel_change_mps2 for m in pooled):.2f} |")
    L += ["", "A deceptive target slows as if yielding, then accelerates: the case a first-order belief "
          "cannot handle (SPEC §4), which motivates higher ToM orders. `aggressive` and `deceptive` targets "
          "never appear in training.", ""]
    if "wide_malicious" in oracle:
        o = oracle["wide_malicious"]
        L += [f"The oracle on the wide malicious suite: {sum(m.collided for m in o)} collisions, "
              f"{sum(m.crossing_time_s is None and not m.collided for m in o)} time-outs of {len(o)}.", ""]
    return L


def _seed_section(results, suite_metrics: dict, oracle: dict) -> list[str]:
    """Per-seed rows of the headline figures, so no headline rests on one set of tables (issue 12)."""
    def case(ab, i, sc, key):
        m = _by_name(results[ab]["runs"][i]["paper_metrics"], sc)
        if not m:
            return math.nan
        return math.nan if key == "min_distance_m" and m[0].collided else getattr(m[0], key)

    def suite(name, i):
        ms = suite_metrics.get(name)
        if not ms or not ms[i]:
            return "–", math.nan
        om = oracle.get("random" if name == "random" else name)
        r = _ratios(ms[i], om) if om is not None else []
        c = sum(m.collided for m in ms[i])
        t = sum(m.crossing_time_s is None and not m.collided for m in ms[i])
        return f"{c} / {t}", (float(np.mean(r)) if r else math.nan)

    seeds = min(len(results[ab]["runs"]) for ab in "ABC")
    cols = [("case A min speed (m/s)", lambda i: case("A", i, "case_a", "min_speed_mps")),
            ("case B RMS jerk", lambda i: case("B", i, "case_b", "comfort_index")),
            ("case C min speed (m/s)", lambda i: case("C", i, "case_c", "min_speed_mps")),
            ("case C crossing (s)", lambda i: case("C", i, "case_c", "crossing_time_s")),
            ("case D +25 % min distance (m)", lambda i: case("C", i, "case_d_25", "min_distance_m")),
            ("case D +50 % min distance (m)", lambda i: case("C", i, "case_d_50", "min_distance_m"))]
    head = [c for c, _ in cols] + ["random malicious: collisions / time-outs", "ratio",
                                   "wide malicious: collisions / time-outs", "ratio"]
    L = ["## Variation over seeds", "",
         "Each headline figure per seed (the claims and tables above are means over these), then its range.", "",
         "| seed | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
    values = {c: [] for c, _ in cols}
    ratios = {"random": [], "wide_malicious": []}
    for i in range(seeds):
        cells = []
        for c, f in cols:
            v = f(i)
            values[c].append(v)
            cells.append("n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}")
        for name in ("random", "wide_malicious"):
            ct, r = suite(name, i)
            ratios[name].append(r)
            cells += [ct, "n/a" if math.isnan(r) else f"{r:.3f}"]
        L.append(f"| {i} | " + " | ".join(cells) + " |")
    rng = lambda v: (lambda x: f"{min(x):.2f}–{max(x):.2f}" if x else "n/a")(  # noqa: E731
        [y for y in v if y is not None and math.isfinite(y)])
    L.append("| min–max | " + " | ".join(rng(values[c]) for c, _ in cols) + " | | "
             + rng(ratios["random"]) + " | | " + rng(ratios["wide_malicious"]) + " |")
    return L + [""]


def _write_report(run, results, rand_metrics, oracle_rand, oracle_paper, figs, seconds,
                  behaviour_metrics: dict | None = None, *, suite_metrics: dict | None = None,
                  oracle: dict | None = None, cpu_seconds: float | None = None) -> Path:
    L = []
    seeds = len(results["C"]["runs"])
    ep = results["C"]["cfg"].qlearning.episodes
    cpu = f" ({cpu_seconds / 60:.1f} CPU-min)" if cpu_seconds is not None else ""
    L += ["# ASEQ reproduction report", "",
          f"Run `{run.name}`: ablations A, B, C each trained with {ep} episodes on a seeded randomized "
          f"suite (malicious and lawful targets), {seeds} seeds each; wall time {seconds / 60:.1f} min{cpu}. "
          "Numbers are mean ± 95 % CI over seeds. Our simulator is a kinematic model, not Prescan/Simulink, "
          "so absolute values are not expected to match; the claims are about directions and orders of magnitude.", ""]
    # claims
    def ms(ab, case, key):
        m = [x for r in results[ab]["runs"] for x in _by_name(r["paper_metrics"], case)]
        return _stat(m, key), m
    (a_min, a_ci, _), a_m = ms("A", "case_a", "min_speed_mps")
    (b_min, b_ci, _), b_m = ms("B", "case_b", "min_speed_mps")
    (c_min, c_ci, _), c_m = ms("C", "case_c", "min_speed_mps")
    (a_cf, a_cfci, _), _ = ms("A", "case_a", "comfort_index")
    (b_cf, b_cfci, _), _ = ms("B", "case_b", "comfort_index")
    d25, d25m = ms("C", "case_d_25", "min_distance_m")
    d50, d50m = ms("C", "case_d_50", "min_distance_m")
    coll = lambda ms_: sum(m.collided for m in ms_)  # noqa: E731
    stuck = lambda ms_: sum(m.crossing_time_s is None and not m.collided for m in ms_)  # noqa: E731
    ok = lambda ms_: coll(ms_) == 0 and stuck(ms_) == 0  # noqa: E731
    outcome = lambda ms_: f"collisions {coll(ms_)}/{len(ms_)}, did not cross {stuck(ms_)}/{len(ms_)}"  # noqa: E731
    near = lambda x, ref, tol: x is not None and not math.isnan(x) and abs(x - ref) <= tol  # noqa: E731
    rows = [
        ("A: ego nearly stops (min speed ≈ 0 near 4 s), then crosses", f"min speed {fmt_mean_ci(a_min, a_ci)} m/s; {outcome(a_m)}",
         "yes" if ok(a_m) and a_min < 1.0 else ("partly" if a_min < 1.0 else "no")),
        ("B: smoother than A, fewer stops", f"comfort (RMS jerk) {fmt_mean_ci(b_cf, b_cfci)} vs A {fmt_mean_ci(a_cf, a_cfci)} m/s³; "
         f"min speed {fmt_mean_ci(b_min, b_ci)} vs {fmt_mean_ci(a_min, a_ci)} m/s; {outcome(b_m)}",
         "yes" if (ok(b_m) and b_cf < a_cf and b_min >= a_min) else ("partly" if (b_cf < a_cf or b_min > a_min) else "no")),
        ("C: min speed ≈ 2.5 m/s, higher than B", f"min speed {fmt_mean_ci(c_min, c_ci)} m/s (B {fmt_mean_ci(b_min, b_ci)}); {outcome(c_m)}",
         "yes" if (ok(c_m) and c_min > b_min and near(c_min, 2.5, 1.0)) else ("partly" if c_min > b_min else "no")),
        ("D: min distance ≈ 5 m (+25 %) and ≈ 3 m (+50 %), no collision",
         f"{fmt_mean_ci(d25[0], d25[1])} m and {fmt_mean_ci(d50[0], d50[1])} m; +25 %: {outcome(d25m)}; +50 %: {outcome(d50m)}",
         "yes" if (ok(d25m) and ok(d50m) and near(d25[0], 5.0, 2.0) and near(d50[0], 3.0, 2.0))
         else ("partly" if coll(d25m) + coll(d50m) == 0 else "no")),
    ]
    all_rand = [m for ms_ in rand_metrics for m in ms_]
    ratios = [m.crossing_time_s / o.crossing_time_s for ms_ in rand_metrics for m, o in zip(ms_, oracle_rand)
              if m.crossing_time_s and o.crossing_time_s]
    r_mean, r_ci, r_n = mean_ci(ratios)
    rows.append((f"(ours, beyond the paper) zero collisions on {len(oracle_rand)} random malicious scenarios (10–18 m/s, gaps ±1.5 s)",
                 f"{outcome(all_rand)} ({seeds} seeds); the oracle crosses {sum(o.crossing_time_s is not None for o in oracle_rand)}"
                 f"/{len(oracle_rand)}", "yes" if ok(all_rand) else ("partly" if coll(all_rand) == 0 else "no")))
    wide_m = (suite_metrics or {}).get("wide_malicious")
    if wide_m:
        all_wide = [m for ms_ in wide_m for m in ms_]
        rows.append((f"(ours, beyond the training distribution) zero collisions and time-outs on {len(wide_m[0])} "
                     "wide malicious scenarios", f"{outcome(all_wide)} ({seeds} seeds)",
                     "yes" if ok(all_wide) else ("partly" if coll(all_wide) == 0 else "no")))
    L += ["## Claims", "", "| claim (paper) | ours | reproduces? |", "|---|---|---|"]
    L += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    L += ["", f"Crossing time relative to the oracle (fastest collision-free crossing with the ego's own limits) on the random suite: "
          f"{fmt_mean_ci(r_mean, r_ci, 3)} (n = {r_n}).", ""]
    # comparative table
    L += ["## Comparative table (paper's framework numbers beside ours)", "",
          "Our rows: case C initial condition (paper's Fig. 8 setting), mean ± 95 % CI over seeds. "
          "The torchrl baselines (DQN, PG, A3C, PPO) are trained by `aseq baselines train` and compared with "
          "these ASEQ runs and the oracle by `aseq compare --run ASEQ=<this run>/train_C_seed0 ... --out DIR`, "
          "which writes its own report; the paper's rows are shown for reference.", "",
          "Comfort index = RMS jerk (m/s³); beside it the mean absolute jerk (m/s³) and the peak acceleration "
          "change per step of 0.1 s (m/s²), for comparison with other definitions (the paper gives none).", "",
          "| framework | crossing time (s) | min speed (m/s) | comfort index | min distance (m) | mean abs jerk | "
          "peak Δa |", "|---|---|---|---|---|---|---|"]
    for k, (ct, mv, cf, md) in PAPER_TABLE.items():
        L.append(f"| {k} (paper) | {ct} | {mv} | {cf} | {md} | – | – |")
    for ab in "ABC":
        m = [x for r in results[ab]["runs"] for x in _by_name(r["paper_metrics"], "case_c")]
        cells = [fmt_mean_ci(*_stat(m, k)[:2]) for k in ("crossing_time_s", "min_speed_mps", "comfort_index")]
        md = "Hit" if any(x.collided for x in m) else fmt_mean_ci(*_stat(m, "min_distance_m")[:2])
        extra = [fmt_mean_ci(*_stat(m, k)[:2]) for k in ("mean_abs_jerk_mps3", "peak_accel_change_mps2")]
        L.append(f"| ours, case {ab} | {' | '.join(cells)} | {md} | {' | '.join(extra)} |")
    o = _by_name(oracle_paper, "case_c")
    L.append(f"| oracle | {o[0].crossing_time_s} | {o[0].min_speed_mps:.2f} | {o[0].comfort_index:.2f} | "
             f"{o[0].min_distance_m:.2f} | {o[0].mean_abs_jerk_mps3:.2f} | {o[0].peak_accel_change_mps2:.2f} |")
    if suite_metrics:
        L += [""] + _suite_section(suite_metrics, oracle or {})
        L += _seed_section(results, suite_metrics, oracle or {})
    elif behaviour_metrics:
        L += ["", "## Other target behaviours (beyond the paper)", "",
              "The full ASEQ (case C) tables, greedy, on single-behaviour random suites (same speeds and gaps as "
              "above; `aggressive` and `deceptive` never appear in training). Per seed:", "",
              "| target | scenarios | collisions | did not cross | mean crossing (s) |", "|---|---|---|---|---|"]
        for b, per_seed in behaviour_metrics.items():
            ct = [m.crossing_time_s for ms_ in per_seed for m in ms_ if m.crossing_time_s]
            L.append(f"| {b} | {len(per_seed[0]) if per_seed else 0} | {' / '.join(str(coll(ms_)) for ms_ in per_seed)} | "
                     f"{' / '.join(str(stuck(ms_)) for ms_ in per_seed)} | {f'{np.mean(ct):.2f}' if ct else '–'} |")
        L += ["", "A deceptive target slows as if yielding, then accelerates: the case a first-order belief "
              "cannot handle (SPEC §4), which motivates higher ToM orders."]
    L += ["", "## Not covered by this run", "",
          "- The torchrl baselines are not trained by this run (see `aseq compare`), nor are the roundabout "
          "generalization test (`aseq generalize`), ToM orders other than 1 (`aseq tom-order`) and learned "
          "adversaries (`aseq adversary train`).",
          "- Cases A, B and C share one initial condition, so each ablation is also evaluated on the others' "
          "scenarios; the speed figures show each ablation on its own case.",
          "- Comfort is RMS jerk of the realised acceleration (SPEC §7); the paper does not define its index, "
          "so its values are not comparable in scale.",
          "", "## Figures", "",
          f"![Case A speed]({figs['case_a']})", f"![Case B speed]({figs['case_b']})", f"![Case C speed]({figs['case_c']})",
          f"![ablations]({figs['ablations']})", f"![Case D speed]({figs['case_d']})", f"![Case D distance]({figs['distance_d']})",
          f"![learning curve]({figs['learning']})", "",
          f"Decision at 1.5 s (paper Fig. 9): {json.dumps(figs['decision_info'])}", "",
          f"![decision at 1.5 s]({figs['decision']})", "", "## Training", "",
          "| ablation | seed | seconds | plateau episode | selected table (episode) |", "|---|---|---|---|---|"]
    for ab in "ABC":
        for i, r in enumerate(results[ab]["runs"]):
            L.append(f"| {ab} | {i} | {r['seconds']:.1f} | {r['plateau']} | {r.get('selected')} |")
    L += ["", "## Per-scenario results (paper cases)", "", "| ablation | seed | scenario | collided | crossing (s) | min speed | "
          "comfort (RMS jerk) | mean abs jerk | peak Δa | min distance |", "|---|---|---|---|---|---|---|---|---|---|"]
    for ab in "ABC":
        for i, r in enumerate(results[ab]["runs"]):
            for m in r["paper_metrics"]:
                L.append(f"| {ab} | {i} | {m.name} | {m.collided} | {m.crossing_time_s} | {m.min_speed_mps:.2f} | "
                         f"{m.comfort_index:.2f} | {m.mean_abs_jerk_mps3:.2f} | {m.peak_accel_change_mps2:.2f} | "
                         f"{m.min_distance_label} |")
    path = run / "report.md"
    from aseq_marl.runs import atomic_write_text
    atomic_write_text(path, "\n".join(L) + "\n")
    return path
