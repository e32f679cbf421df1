"""Sweeps: a grid of train and eval jobs, run on a local process pool or on Ray (``aseq sweep FILE``).

A sweep file (TOML or JSON) names the seeds, the scenario suites to evaluate
on, and either a training grid (ASEQ config fields, dotted, each with a list
of values; the grid is their product), a list of policies to evaluate, or
both::

    name = "alpha-by-ablation"
    seeds = [0, 1, 2]
    suites = ["paper", "random:200:2024"]        # built-in name, TOML path, or random|wide:N:SEED[:behaviour]

    [train.base]                                 # AgentConfig fields for every train job
    qlearning = { episodes = 3000, alpha_schedule = "constant" }   # alpha: the constant schedule's step

    [train.grid]                                 # dotted field -> values
    ablation = ["B", "C"]
    "qlearning.alpha" = [0.1, 0.2]

    [eval]
    policies = ["oracle", "constant"]            # evaluated on every suite with every seed

A grid value for a field that has no effect given the others (``qlearning.alpha`` under the
default ``alpha_schedule = "visits"``, :meth:`aseq_marl.model.config.Config.inert_fields`) is
refused naming the field: every job of it would train the same table.

Each train job trains one config with one seed (:func:`aseq_marl.training.train`)
and evaluates the trained table on every suite; each eval job evaluates one
policy on every suite with one seed. A job is a plain ``dict`` run by the
top-level function :func:`run_job` (picklable for both backends), and it seeds
everything from its own spec, so results do not depend on which worker ran it
or in which order. :func:`aggregate` reduces the per-seed rows to one table:
for each grid point (or policy) and suite, the mean and 95 % confidence
half-width over seeds (:func:`aseq_marl.metrics.mean_ci`) of the collision
rate and the episode metrics of SPEC §7.

:func:`run_jobs` is the execution layer, shared with ``aseq reproduce``: it
runs any picklable top-level function over a list of jobs on the local pool
(``backend="local"``, ``workers`` processes, in-process for 1) or on Ray
(``backend="ray"``; ``address`` joins a running cluster, else a local
instance with ``workers`` CPUs starts and is shut down afterwards), and
returns the results in job order.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from aseq_marl.model.config import Config, ConfigError, param

BACKENDS = ("local", "ray")
METRICS = ("collision_rate", "crossing_time_s", "min_speed_mps", "comfort_index", "min_distance_m")
"""The per-suite figures each job reports and the table aggregates (SPEC §7; means over a suite's episodes)."""


class SweepError(ConfigError):
    """A sweep file is invalid; the message names the key."""


@dataclass(frozen=True)
class SweepOptions(Config):
    """The scalar options of a sweep file (the grid, seeds and suites are lists, checked by :func:`load_sweep`)."""

    name: str = param("sweep", "-", "the sweep's name, used in its output folder")
    eval_seed_offset: int = param(0, "-", "eval seed = job seed + this (the env seed of the evaluation episodes)",
                                  low=0)


MAX_JOBS = 100_000
"""A sweep may expand to at most this many jobs (a typo in a grid should not start a million runs)."""


# -----------------------------------------------------------------------------
# the sweep file
# -----------------------------------------------------------------------------

def _agent_config_class():
    """The ASEQ agent's config class."""
    from agents.aseq_agent import AgentConfig
    return AgentConfig


def _int_list(value, key: str) -> list[int]:
    if not isinstance(value, list) or not value:
        raise SweepError(f"sweep key '{key}' must be a non-empty list of integers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise SweepError(f"sweep key '{key}' must hold non-negative integers, got {v!r}")
    if len(set(value)) != len(value):
        raise SweepError(f"sweep key '{key}' has duplicates: {value!r}")
    return list(value)


def _str_list(value, key: str) -> list[str]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise SweepError(f"sweep key '{key}' must be a non-empty list of strings, got {value!r}")
    if len(set(value)) != len(value):
        raise SweepError(f"sweep key '{key}' has duplicates: {value!r}")
    return list(value)


def _set_dotted(tree: dict, dotted: str, value) -> None:
    parts = dotted.split(".")
    node = tree
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise SweepError(f"train.grid key '{dotted}': '{p}' is not a config section")
        node = nxt
    node[parts[-1]] = value


def _merge(base: Mapping, extra: Mapping) -> dict:
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.items()}
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def parse_sweep(data: Mapping[str, Any], source: str = "sweep") -> dict:
    """Validate a parsed sweep file and resolve it: defaults filled in, every
    train config built once (so a bad field fails here, with its name, before
    any job runs). Returns the resolved sweep (plain, JSON-serialisable)."""
    if not isinstance(data, Mapping):
        raise SweepError(f"{source}: a sweep file must be a table/object, got {type(data).__name__}")
    known = {"name", "seeds", "suites", "train", "eval", "eval_seed_offset"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise SweepError(f"{source}: unknown sweep key '{unknown[0]}' (known: {', '.join(sorted(known))})")
    opts = SweepOptions.from_dict({k: data[k] for k in ("name", "eval_seed_offset") if k in data})
    if not opts.name or any(c in opts.name for c in "/\\\0") or opts.name in (".", ".."):
        raise SweepError(f"{source}: sweep key 'name' must be a plain file name, got {opts.name!r}")
    seeds = _int_list(data.get("seeds", [0]), "seeds")
    suites = _str_list(data.get("suites", ["paper"]), "suites")
    for s in suites:
        resolve_suite(s)  # fails early on a bad suite
    train = data.get("train")
    ev = data.get("eval")
    if train is None and ev is None:
        raise SweepError(f"{source}: a sweep needs a 'train' table, an 'eval' table, or both")
    out: dict = {"name": opts.name, "eval_seed_offset": opts.eval_seed_offset, "seeds": seeds, "suites": suites}
    if train is not None:
        if not isinstance(train, Mapping) or set(train) - {"base", "grid"}:
            raise SweepError(f"{source}: 'train' takes the tables 'base' and 'grid', got {train!r}")
        base = train.get("base", {})
        grid = train.get("grid", {})
        if not isinstance(base, Mapping) or not isinstance(grid, Mapping):
            raise SweepError(f"{source}: 'train.base' and 'train.grid' must be tables")
        for k, vals in grid.items():
            if not isinstance(vals, list) or not vals:
                raise SweepError(f"train.grid key '{k}' must be a non-empty list of values, got {vals!r}")
        n = math.prod(len(v) for v in grid.values()) * len(seeds)
        if n > MAX_JOBS:  # before the product is built: a huge grid must not take the memory first
            raise SweepError(f"{source}: the train grid expands to {n} jobs, more than {MAX_JOBS}")
        points = grid_points(grid)
        AgentConfig = _agent_config_class()
        configs = []
        for point in points:
            overrides = dict(base)
            for k, v in point.items():
                tree: dict = {}
                _set_dotted(tree, k, v)
                overrides = _merge(overrides, tree)
            try:
                configs.append(AgentConfig.from_dict(overrides).to_dict())
            except ConfigError as exc:
                raise SweepError(f"train grid point {point}: {exc}") from None
        out["train"] = {"base": dict(base), "grid": {k: list(v) for k, v in grid.items()}, "points": points,
                        "configs": configs}
    if ev is not None:
        if not isinstance(ev, Mapping) or set(ev) - {"policies"}:
            raise SweepError(f"{source}: 'eval' takes the key 'policies', got {ev!r}")
        out["eval"] = {"policies": _str_list(ev.get("policies"), "eval.policies")}
        for policy in out["eval"]["policies"]:
            _check_policy(policy)  # fails early on a bad policy, before the output folder is written
    n = (len(out.get("train", {}).get("points", [])) + len(out.get("eval", {}).get("policies", []))) * len(seeds)
    if n > MAX_JOBS:
        raise SweepError(f"{source}: the sweep expands to {n} jobs, more than {MAX_JOBS}")
    return out


def _check_policy(spec: str) -> None:
    """Raise :class:`SweepError` unless ``spec`` is a policy ``aseq eval --policy`` can play."""
    from aseq_marl.experiments import check_policy_spec, make_policy
    from envs.intersection import IntersectionEnv
    try:
        check_policy_spec(spec)
        make_policy(spec, IntersectionEnv(scenarios="paper"))
    except ValueError as exc:
        raise SweepError(f"sweep key 'eval.policies': {exc}") from None


def load_sweep(path: str | os.PathLike) -> dict:
    """Read a sweep file (``.toml`` or ``.json``) and resolve it (:func:`parse_sweep`)."""
    p = Path(path)
    if p.is_dir():
        raise SweepError(f"sweep file {str(p)!r} is a folder, expected a .toml or .json file")
    if not p.exists():
        raise FileNotFoundError(f"sweep file {str(p)!r} does not exist")
    from aseq_marl.model.files import MAX_CONFIG_BYTES, DuplicateKeyError, loads_json, loads_toml, read_bounded
    try:
        text = read_bounded(p, MAX_CONFIG_BYTES, "sweep file", SweepError).decode("utf-8")
        data = loads_json(text) if p.suffix.lower() == ".json" else loads_toml(text)
    except DuplicateKeyError as exc:
        raise SweepError(f"{p}: {exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SweepError(f"{p}: cannot parse: {exc}") from None
    except RecursionError:
        raise SweepError(f"{p}: cannot parse: nested too deeply") from None
    return parse_sweep(data, str(p))


def grid_points(grid: Mapping[str, Sequence]) -> list[dict]:
    """The product of the grid's value lists, in file order (last key fastest); ``[{}]`` for no grid."""
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def resolve_suite(spec: str) -> list:
    """Scenarios of a suite spec: a built-in name or TOML path (:func:`envs.scenarios.load_scenarios`),
    or ``random:N:SEED[:BEHAVIOUR]`` / ``wide:N:SEED[:BEHAVIOUR]`` (:func:`envs.scenarios.suite_from_spec`,
    malicious by default)."""
    from envs.scenarios import SUITE_SPEC_KINDS, ScenarioError, load_scenarios, suite_from_spec
    if spec.split(":", 1)[0] in SUITE_SPEC_KINDS and ":" in spec:
        try:
            return suite_from_spec(spec, prefix="sweep")
        except ScenarioError as exc:
            raise SweepError(str(exc)) from None
    return load_scenarios(spec)


def make_jobs(sweep: Mapping, out: str | os.PathLike | None = None) -> list[dict]:
    """The sweep's jobs, one plain dict each, in a fixed order: train points × seeds, then policies × seeds.
    With ``out``, train jobs write their run folders under ``out/runs``."""
    jobs: list[dict] = []
    train = sweep.get("train")
    if train:
        for p, (point, cfg) in enumerate(zip(train["points"], train["configs"])):
            for seed in sweep["seeds"]:
                k = len(jobs)
                run_dir = str(Path(out) / "runs" / f"job{k:05d}_point{p}_seed{seed}") if out is not None else None
                jobs.append({"index": k, "kind": "train", "params": dict(point), "point": p, "seed": seed,
                             "config": cfg, "suites": list(sweep["suites"]), "run_dir": run_dir,
                             "eval_seed": seed + sweep.get("eval_seed_offset", 0)})
    ev = sweep.get("eval")
    if ev:
        for policy in ev["policies"]:
            for seed in sweep["seeds"]:
                jobs.append({"index": len(jobs), "kind": "eval", "params": {"policy": policy}, "seed": seed,
                             "policy": policy, "suites": list(sweep["suites"]),
                             "eval_seed": seed + sweep.get("eval_seed_offset", 0)})
    return jobs


# -----------------------------------------------------------------------------
# jobs
# -----------------------------------------------------------------------------

def _suite_row(policy: str, suite: str, seed: int) -> dict:
    from aseq_marl.experiments import run_suite
    from aseq_marl.metrics import summarize
    _, metrics = run_suite(policy, resolve_suite(suite), seed=seed)
    s = summarize(metrics)
    row = {"suite": suite, "episodes": s["episodes"], "collisions": s["collisions"],
           "collision_rate": s["collision_rate"]}
    for key in METRICS[1:]:
        row[key] = s[key]["mean"]
    return row


def run_job(job: Mapping[str, Any]) -> dict:
    """Run one sweep job (a plain dict from :func:`make_jobs`) and return its rows, one per suite.

    A train job trains ``job["config"]`` with ``job["seed"]`` (torch pinned to
    one thread) into ``job["run_dir"]`` (a temporary folder when None) and
    evaluates the table; an eval job evaluates ``job["policy"]``. Evaluation
    episodes use ``job["eval_seed"]``. Everything is seeded from the job, so
    the rows do not depend on the worker or the order.
    """
    import tempfile
    t0 = time.perf_counter()
    rows: list[dict] = []
    if job["kind"] == "train":
        from aseq_marl.training import train
        cfg = _agent_config_class().from_dict(job["config"], check_inert=False)
        with tempfile.TemporaryDirectory(prefix="aseq_sweep_") as tmp:
            run_dir = job.get("run_dir") or str(Path(tmp) / "run")
            res = train(cfg, seed=int(job["seed"]), out_dir=run_dir, progress=False)
            for suite in job["suites"]:
                rows.append(_suite_row(run_dir, suite, int(job["eval_seed"])))
        extra = {"train_seconds": res.seconds, "plateau_episode": res.plateau_episode}
    elif job["kind"] == "eval":
        for suite in job["suites"]:
            rows.append(_suite_row(job["policy"], suite, int(job["eval_seed"])))
        extra = {}
    else:
        raise SweepError(f"job {job.get('index')}: unknown kind {job.get('kind')!r}")
    return {"index": job["index"], "kind": job["kind"], "params": dict(job["params"]), "seed": job["seed"],
            "rows": rows, "seconds": time.perf_counter() - t0, **extra}


def apply_args(call: tuple) -> Any:
    """``(fn, args)`` -> ``fn(*args)``: lets :func:`run_jobs` run positional-argument jobs."""
    fn, args = call
    return fn(*args)


# -----------------------------------------------------------------------------
# the execution layer
# -----------------------------------------------------------------------------

def _check_workers(workers) -> int:
    workers = workers if workers is not None else (os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 1024:
        raise SweepError(f"workers must be an integer in 1..1024, got {workers!r}")
    return workers


def run_jobs(jobs: Sequence, fn: Callable[[Any], Any] = run_job, *, backend: str = "local",
             workers: int | None = None, address: str | None = None, desc: str | None = None) -> list:
    """``[fn(job) for job in jobs]``, in job order, on the chosen backend.

    Parameters
    ----------
    jobs : picklable job descriptions (plain dicts for sweeps)
    fn : an importable top-level function (pickled by reference)
    backend : ``"local"`` — a process pool of ``workers`` spawned processes
        (in this process when ``workers`` is 1) — or ``"ray"``
    workers : parallel jobs (default: CPU cores); for Ray, the CPUs of the local
        instance it starts (ignored with ``address``)
    address : Ray only: join this running cluster (e.g. ``"auto"`` or ``"ray://host:10001"``)
    desc : a progress bar label (tqdm on stderr), or None for none
    """
    if backend not in BACKENDS:
        raise SweepError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if address is not None and backend != "ray":
        raise SweepError("address is for backend 'ray' only")
    workers = _check_workers(workers)
    jobs = list(jobs)
    if not jobs:
        return []
    if backend == "ray":
        return _run_ray(jobs, fn, workers, address, desc)
    return _run_local(jobs, fn, workers, desc)


def _bar(total: int, desc: str | None):
    if desc is None:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="job")


def _run_local(jobs: list, fn, workers: int, desc: str | None) -> list:
    bar = _bar(len(jobs), desc)
    try:
        if workers == 1:
            out = []
            for j in jobs:
                out.append(fn(j))
                if bar is not None:
                    bar.update()
            return out
        import concurrent.futures as cf
        import multiprocessing as mp
        out = [None] * len(jobs)
        with cf.ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(fn, j): k for k, j in enumerate(jobs)}
            for f in cf.as_completed(futs):
                out[futs[f]] = f.result()
                if bar is not None:
                    bar.update()
        return out
    finally:
        if bar is not None:
            bar.close()


def _project_root() -> str:
    return str(Path(__file__).resolve().parent.parent)


def ray_available() -> bool:
    """Whether the optional extra ``ray`` is installed."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _run_ray(jobs: list, fn, workers: int, address: str | None, desc: str | None) -> list:
    try:
        import ray
    except ImportError:
        raise SweepError("backend 'ray' needs the extra: pip install -e '.[ray]'") from None
    started = False
    if not ray.is_initialized():
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:
            # the workers of a local instance inherit this environment: let them import this checkout
            # (the raylet started by ray.init inherits it; this process's environment is restored after)
            root = _project_root()
            before = os.environ.get("PYTHONPATH")
            paths = [p for p in (before or "").split(os.pathsep) if p]
            if root not in paths:
                os.environ["PYTHONPATH"] = os.pathsep.join([root, *paths])
            try:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                         configure_logging=False)
            finally:
                if before is None:
                    os.environ.pop("PYTHONPATH", None)
                else:
                    os.environ["PYTHONPATH"] = before
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        refs = [remote.remote(j) for j in jobs]
        bar = _bar(len(refs), desc)
        if bar is not None:
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                bar.update(len(done))
            bar.close()
        return ray.get(refs)  # in job order
    finally:
        if started:
            ray.shutdown()


# -----------------------------------------------------------------------------
# aggregation and output
# -----------------------------------------------------------------------------

def aggregate(results: Iterable[Mapping]) -> list[dict]:
    """One row per (job kind, grid point or policy, suite): the number of seeds and,
    for each of :data:`METRICS`, the mean over seeds and its 95 % CI half-width
    (:func:`aseq_marl.metrics.mean_ci`; NaN -> None). Rows come in the jobs' order
    of first appearance, so the table does not depend on scheduling."""
    from aseq_marl.metrics import mean_ci
    groups: dict[tuple, dict] = {}
    for r in sorted(results, key=lambda r: r["index"]):
        for row in r["rows"]:
            key = (r["kind"], json.dumps(r["params"], sort_keys=True), row["suite"])
            g = groups.setdefault(key, {"kind": r["kind"], "params": dict(r["params"]), "suite": row["suite"],
                                        "seeds": [], "values": {m: [] for m in METRICS}})
            g["seeds"].append(r["seed"])
            for m in METRICS:
                g["values"][m].append(row[m])
    table = []
    for g in groups.values():
        out = {"kind": g["kind"], **{f"param.{k}": v for k, v in g["params"].items()}, "suite": g["suite"],
               "n_seeds": len(g["seeds"])}
        for m in METRICS:
            mean, ci, n = mean_ci(g["values"][m])
            out[f"{m}.mean"] = None if math.isnan(mean) else mean
            out[f"{m}.ci95"] = None if math.isnan(ci) else ci
            out[f"{m}.n"] = n
        table.append(out)
    return table


def _columns(table: list[dict]) -> list[str]:
    cols: list[str] = []
    for row in table:
        for k in row:
            if k not in cols:
                cols.append(k)
    return cols


def table_csv(table: list[dict]) -> str:
    """The aggregated table as CSV (every column; empty cells for None)."""
    cols = _columns(table)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for row in table:
        w.writerow(["" if row.get(c) is None else row.get(c) for c in cols])
    return buf.getvalue()


def table_markdown(table: list[dict], digits: int = 3) -> str:
    """The aggregated table as Markdown: ``mean ± ci`` per metric."""
    params = [c for c in _columns(table) if c.startswith("param.")]
    head = ["kind", *[p[len("param."):] for p in params], "suite", "seeds", *METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in table:
        cells = [row["kind"], *[str(row.get(p, "")) for p in params], row["suite"], str(row["n_seeds"])]
        for m in METRICS:
            mean, ci = row[f"{m}.mean"], row[f"{m}.ci95"]
            cells.append("n/a" if mean is None else f"{mean:.{digits}f}" if ci is None
                         else f"{mean:.{digits}f} ± {ci:.{digits}f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _check_out(out: Path) -> None:
    """The output folder must be new or empty, and writable: checked before any job runs."""
    from aseq_marl.runs import check_out_path
    check_out_path(out)  # a file among its parents, a read-only place: one line naming --out
    if out.exists() and not out.is_dir():
        raise SweepError(f"output {str(out)!r} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        raise SweepError(f"output folder {str(out)!r} is not empty (sweeps never mix runs)")
    out.mkdir(parents=True, exist_ok=True)
    probe = out / ".write_test"
    probe.write_text("")
    probe.unlink()


def _write_atomic(path: Path, text: str) -> None:
    """:func:`aseq_marl.model.files.atomic_write_text` (a failed write leaves no temporary)."""
    from aseq_marl.model.files import atomic_write_text
    atomic_write_text(path, text)


def run_sweep(sweep: Mapping | str | os.PathLike, out: str | os.PathLike | None = None, *, backend: str = "local",
              workers: int | None = None, address: str | None = None, progress: bool = False) -> dict:
    """Run a sweep (a resolved dict or a file) and aggregate it.

    With ``out`` (a new or empty folder, checked before any job runs) writes
    ``sweep.json`` (the resolved sweep), ``results.csv``, ``results.md`` and
    ``results.json`` (the aggregated table), ``jobs.json`` (every job's rows,
    seconds included) and ``run.json`` (backend, workers, wall time, jobs/s).

    Returns ``{"sweep", "table", "jobs", "run"}``.
    """
    sweep = load_sweep(sweep) if isinstance(sweep, (str, os.PathLike)) else parse_sweep(sweep)
    if backend not in BACKENDS:
        raise SweepError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    workers = _check_workers(workers)
    out_path = Path(out) if out is not None else None
    if out_path is not None:
        _check_out(out_path)
        _write_atomic(out_path / "sweep.json", json.dumps(sweep, indent=2))
    jobs = make_jobs(sweep, out_path)
    if any(j["kind"] == "train" and j["config"].get("ablation") == "C" for j in jobs):
        # fit (or load) the default ToM network once, before the workers need it
        from aseq_marl import tom_fit as tom
        AgentConfig = _agent_config_class()
        for cfg in {json.dumps(j["config"]["tom"], sort_keys=True) for j in jobs if j["kind"] == "train"}:
            tom.default_model(cfg=AgentConfig.from_dict({"tom": json.loads(cfg)}).tom)
    t0 = time.perf_counter()
    results = run_jobs(jobs, run_job, backend=backend, workers=workers, address=address,
                       desc=f"sweep {sweep['name']}" if progress else None)
    wall = time.perf_counter() - t0
    table = aggregate(results)
    run = {"backend": backend, "workers": workers, "address": address, "jobs": len(jobs), "wall_s": wall,
           "jobs_per_s": len(jobs) / wall if wall > 0 else math.nan, "cpu_count": os.cpu_count(),
           "python": sys.version.split()[0]}
    from aseq_marl.runs import environment_info
    run["environment"] = environment_info()  # library versions and platform, as in every run's config.json
    if out_path is not None:
        _write_atomic(out_path / "results.json", json.dumps(table, indent=2))
        _write_atomic(out_path / "results.csv", table_csv(table))
        _write_atomic(out_path / "results.md", f"# sweep {sweep['name']}\n\n" + table_markdown(table))
        _write_atomic(out_path / "jobs.json", json.dumps(results, indent=2, default=str))
        _write_atomic(out_path / "run.json", json.dumps(run, indent=2))
    return {"sweep": sweep, "table": table, "jobs": results, "run": run}


__all__ = ["BACKENDS", "METRICS", "SweepError", "SweepOptions", "aggregate", "apply_args", "grid_points", "load_sweep",
           "make_jobs", "parse_sweep", "ray_available", "resolve_suite", "run_job", "run_jobs", "run_sweep",
           "table_csv", "table_markdown"]
