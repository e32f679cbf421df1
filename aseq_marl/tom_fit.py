"""Fitting the ToM network from simulated history (SPEC §4: "analyzing historical data").

Experiment work on top of the method: :func:`generate_history` runs episodes
with labelled scripted targets (lawful 0, malicious 1) and scripted egos and
turns what the ego saw into evidence rows; :func:`default_model` fits and
caches the default network the ASEQ agent uses; :func:`fit_main` is
``aseq tom fit``. The network, its fitting and the belief filter themselves are
in :mod:`aseq_marl.method.tom`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from aseq_marl.method.tom.belief import evaluate
from aseq_marl.method.tom.config import EVIDENCE_NODES, LABEL, ToMConfig
from aseq_marl.method.tom.evidence import EvidenceBins
from aseq_marl.method.tom.network import VERSION, ToMModel, fit
from aseq_marl.model.config import EnvConfig
from aseq_marl.model.files import atomic_write_text
from envs import observation as O
from envs.scenarios import TARGET_SPEED_RANGE_MPS


@dataclass(frozen=True)
class TargetVariant:
    """A labelled scripted target for the history."""

    behavior: str
    """registered target behaviour (:mod:`agents.registry`)"""
    label: int
    """0 lawful, 1 malicious"""
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """the behaviour's parameters"""


TARGET_VARIANTS: dict[str, TargetVariant] = {
    "lawful": TargetVariant("lawful", 0),
    "malicious": TargetVariant("malicious", 1),
    "malicious_10": TargetVariant("malicious", 1, {"overspeed": 0.10}),
    "malicious_25": TargetVariant("malicious", 1, {"overspeed": 0.25}),
    "malicious_50": TargetVariant("malicious", 1, {"overspeed": 0.50}),
    "aggressive": TargetVariant("aggressive", 1),
    "deceptive": TargetVariant("deceptive", 1),
}
"""Named target variants :func:`generate_history` can draw (the speeding ones are the paper's +10/25/50 %)."""

DEFAULT_BEHAVIORS: dict[str, float] = {"lawful": 0.5, "malicious": 0.1, "malicious_10": 0.1, "malicious_25": 0.1,
                                       "malicious_50": 0.1, "aggressive": 0.1}
"""Sampling weights of the default history: half lawful, half malicious (aggressive
counted malicious). ``deceptive`` is left out: it is the target an order-1 belief
is *not* expected to see through (SPEC §5), and training on its feint would
teach the model that yielding is malicious."""

DEFAULT_EGO_POLICIES: dict[str, float] = {"constant": 1.0, "yielding": 1.0, "random": 1.0}
"""Scripted ego policies (:data:`agents.scripted.EGO_POLICIES`) of the default history."""


def _normalised(weights: Mapping[str, float], known: Iterable[str], what: str) -> tuple[list[str], np.ndarray]:
    known = set(known)
    names = list(weights)
    if not names:
        raise ValueError(f"{what}: no entries given")
    for n in names:
        if n not in known:
            raise ValueError(f"{what}: unknown name {n!r} (known: {', '.join(sorted(known))})")
        w = weights[n]
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not (w >= 0 and math.isfinite(w)):
            raise ValueError(f"{what}: weight of {n!r} must be a finite number >= 0, got {w!r}")
    p = np.array([float(weights[n]) for n in names])
    if p.sum() <= 0:
        raise ValueError(f"{what}: weights sum to 0")
    return names, p / p.sum()


class _Recorder:
    """Wraps the ego policy and records what it sees at every decision."""

    def __init__(self, policy):
        self.policy = policy
        self.seen: list[np.ndarray] = []

    def reset(self, seed=None):
        self.seen = []
        self.policy.reset(seed)

    def act(self, obs):
        self.seen.append(obs.copy())
        return self.policy.act(obs)


HISTORY_COLUMNS = (*EVIDENCE_NODES, LABEL, "episode", "step", "variant", "ego_policy")
"""Columns of :func:`generate_history`'s frame."""


def generate_history(n_episodes: int, seed: int, behaviors: Mapping[str, float] | None = None, *,
                     ego_policies: Mapping[str, float] | None = None, cfg: ToMConfig | None = None,
                     env_config: EnvConfig | None = None, target_speed_mps: tuple[float, float] = TARGET_SPEED_RANGE_MPS,
                     progress: bool = False):
    """Simulate labelled episodes and return one row per ego decision step.

    Each episode draws a target variant (``behaviors``: names of
    :data:`TARGET_VARIANTS` -> weights, default :data:`DEFAULT_BEHAVIORS`) and a
    scripted ego policy (``ego_policies``, default :data:`DEFAULT_EGO_POLICIES`),
    and one scenario from a seeded :func:`envs.scenarios.random_suite` (a real
    conflict: both at constant speed would meet at the conflict point within
    1.5 s of each other). Steps where the target has left the map are not
    recorded (the filter skips them too).

    Returns
    -------
    pandas.DataFrame with the columns :data:`HISTORY_COLUMNS`: the evidence
    states, the label ``malicious`` (0/1), the episode index, the step index,
    the variant name and the ego policy name. Same arguments, same frame.
    """
    import pandas as pd

    from agents.scripted import EGO_POLICIES, make_ego_policy
    from aseq_marl.episode import run_episode
    from envs import intersection_v0
    from envs.scenarios import random_suite

    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
    cfg = cfg or ToMConfig()
    env_config = env_config or EnvConfig()
    variants, p_var = _normalised(behaviors or DEFAULT_BEHAVIORS, TARGET_VARIANTS, "behaviors")
    egos, p_ego = _normalised(ego_policies or DEFAULT_EGO_POLICIES, EGO_POLICIES, "ego_policies")
    disc = EvidenceBins(cfg, env_config.world.speed_limit_mps)
    rng = np.random.default_rng(seed)
    first = random_suite(1, seed)[0]
    env = intersection_v0.parallel_env(scenarios=first, config=env_config)
    ego_pols = {name: _Recorder(make_ego_policy(name, env.accelerations("ego"))) for name in egos}
    cols: dict[str, list] = {c: [] for c in HISTORY_COLUMNS}
    episodes = range(n_episodes)
    if progress:
        from tqdm import tqdm
        episodes = tqdm(episodes, desc="tom history", unit="ep")
    for ep in episodes:
        vname = variants[int(rng.choice(len(variants), p=p_var))]
        ename = egos[int(rng.choice(len(egos), p=p_ego))]
        ep_seed = int(rng.integers(2**31 - 1))
        var = TARGET_VARIANTS[vname]
        sc = random_suite(1, ep_seed, target_speed_mps=target_speed_mps, behaviors={var.behavior: 1.0},
                          prefix=f"tom{ep}")[0]
        sc = dataclasses.replace(sc, target=dataclasses.replace(sc.target, params=dict(var.params)))
        rec = ego_pols[ename]
        run_episode(env, {"ego": rec}, seed=ep_seed, scenario=sc)
        for step, obs in enumerate(rec.seen):
            if obs[O.OTHER_PRESENT] < 0.5:
                continue
            for node, state in zip(EVIDENCE_NODES, disc(obs)):
                cols[node].append(state)
            cols[LABEL].append(var.label)
            cols["episode"].append(ep)
            cols["step"].append(step)
            cols["variant"].append(vname)
            cols["ego_policy"].append(ename)
    df = pd.DataFrame(cols)
    for c in (*EVIDENCE_NODES, LABEL, "episode", "step"):
        df[c] = df[c].astype(np.int64)
    df.attrs.update(n_episodes=n_episodes, seed=seed, speed_limit_mps=disc.speed_limit_mps)
    return df

DEFAULT_EPISODES = 240
"""episodes of the history :func:`default_model` fits on"""
DEFAULT_SEED = 0
"""seed of that history"""
CACHE_ENV = "ASEQ_MARL_CACHE_DIR"
"""environment variable naming the cache folder (default ``$XDG_CACHE_HOME/aseq-marl``,
else ``~/.cache/aseq-marl``); the fitted default model goes to its ``tom/`` folder"""
_MEMO: dict[str, ToMModel] = {}


def cache_root() -> Path:
    """The user cache folder of this project (see :data:`CACHE_ENV`). Never the current folder:
    a file planted there must not replace the model, and a read-only checkout must work."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]).expanduser() / "aseq-marl"
    try:
        return Path.home() / ".cache" / "aseq-marl"
    except RuntimeError:  # no home folder
        import tempfile
        return Path(tempfile.gettempdir()) / f"aseq-marl-cache-{os.getuid() if hasattr(os, 'getuid') else 0}"


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _load_cached(path: Path, key: str, cfg: ToMConfig) -> ToMModel | None:
    """The cached model if its file, its checksum file and its key all agree; else None."""
    from aseq_marl.model.files import MAX_CONFIG_BYTES, MAX_MODEL_BYTES, loads_json, read_bounded
    try:
        data = read_bounded(path, MAX_MODEL_BYTES, "cached ToM model")
        expected = read_bounded(path.with_suffix(".sha256"), MAX_CONFIG_BYTES, "checksum file").decode().strip()
    except (OSError, ValueError):
        return None
    if _digest(data) != expected:
        return None  # damaged, half written or edited: refit
    try:
        model = ToMModel.from_dict(loads_json(data))
    except ValueError:
        return None
    if model.metadata.get("cache_key") != key or model.config.model_fields() != cfg.model_fields():
        return None
    return model


def _store(model: ToMModel, path: Path) -> bool:
    """Write the model and its checksum file; False (and a warning) if the cache is not writable."""
    try:
        model.save(path)
        digest = _digest(path.read_bytes())
        atomic_write_text(path.with_suffix(".sha256"), digest + "\n")  # a full disk leaves no half-written file
        return True
    except OSError as exc:
        warnings.warn(f"ToM model cache {str(path.parent)!r} is not writable ({exc.strerror or exc}); "
                      f"the fitted model is kept in memory only", RuntimeWarning, stacklevel=3)
        return False


def default_model(cache_dir: str | os.PathLike | None = None, *, cfg: ToMConfig | None = None,
                  episodes: int = DEFAULT_EPISODES, seed: int = DEFAULT_SEED, use_cache: bool = True) -> ToMModel:
    """A model fitted on a small seeded default history (a few seconds; cached).

    The fitted model is memoised in-process and cached as JSON in ``cache_dir``
    (default :func:`cache_root` ``/ "tom"``), named by a SHA-256 content hash of
    the fit config (network fields, prior, episodes, seed, file version) and of the
    default env config the history is simulated in (its world: the actuator). What is
    loaded is verified — the file's SHA-256 against its ``.sha256`` companion, the
    hash key in its metadata, its network fields — and refitted (and rewritten)
    when anything fails; an unwritable cache (read-only, no home) only costs the
    refit. Delete the folder to refit after changes of the simulator's code.
    """
    cfg = cfg or ToMConfig()
    # the simulated history depends on the default world too (e.g. the ego's actuator): a model
    # fitted before a change of it must not be loaded after it
    key_src = json.dumps({"cfg": cfg.model_fields(), "prior": cfg.prior_malicious, "episodes": episodes,
                          "seed": seed, "version": VERSION, "env": EnvConfig().to_dict()}, sort_keys=True)
    key = hashlib.sha256(key_src.encode()).hexdigest()
    model = _MEMO.get(key) if use_cache else None
    if model is None:
        folder = Path(cache_dir) if cache_dir is not None else cache_root() / "tom"
        path = folder / f"tom_default_{key[:16]}.json"
        if use_cache:
            model = _load_cached(path, key, cfg)
        if model is None:
            hist = generate_history(episodes, seed, cfg=cfg)
            model = fit(hist, cfg, metadata={"source": "default_model", "cache_key": key})
            if use_cache:
                _store(model, path)
        if use_cache:
            _MEMO[key] = model
    # the runtime fields (order, epsilon, filter settings) are the caller's
    if model.config != cfg:
        model = model.with_config(cfg)
    return model


def fit_main(out: str, episodes: int = 400, seed: int = 0, *, cfg: ToMConfig | None = None,
             holdout_episodes: int | None = None, progress: bool = True) -> dict[str, Any]:
    """``aseq tom fit --out FILE [--episodes N] [--seed S]``: generate, fit, evaluate, save.

    The held-out set is a separate seeded history (seed ``seed + 1_000_003``,
    ``holdout_episodes`` episodes, default a quarter of ``episodes``, at least 40).

    Returns a summary: ``file``, ``rows``, ``episodes``, ``seed``,
    ``holdout_rows``, the accuracies of :func:`evaluate` on the held-out set,
    ``fit_seconds``.
    """
    cfg = cfg or ToMConfig()
    t0 = time.perf_counter()
    hist = generate_history(episodes, seed, cfg=cfg, progress=progress)
    model = fit(hist, cfg, metadata={"source": "aseq tom fit"})
    fit_s = time.perf_counter() - t0
    n_hold = holdout_episodes if holdout_episodes is not None else max(episodes // 4, 40)
    hold_seed = seed + 1_000_003
    hold = generate_history(n_hold, hold_seed, cfg=cfg, progress=progress)
    scores = evaluate(model, hold, cfg)
    model.metadata.update({"holdout_seed": hold_seed, "holdout_episodes": n_hold,
                           **{f"holdout_{k}": v for k, v in scores.items()}})
    path = model.save(out)
    return {"file": str(path), "rows": int(len(hist)), "episodes": episodes, "seed": seed,
            "holdout_rows": int(len(hold)), "holdout_episodes": n_hold, "holdout_seed": hold_seed,
            **scores, "fit_seconds": round(fit_s, 3)}


def default_model_file(cfg: ToMConfig | None = None) -> Path:
    """A file holding the default model (the cache file when it is writable, else a
    temporary copy): for code that takes a model by path, such as worker processes."""
    cfg = cfg or ToMConfig()
    model = default_model(cfg=cfg)
    key = model.metadata.get("cache_key", "")
    path = cache_root() / "tom" / f"tom_default_{key[:16]}.json"
    if path.is_file():
        return path
    import tempfile
    return model.save(Path(tempfile.mkdtemp(prefix="aseq-tom-")) / "tom_default.json")
