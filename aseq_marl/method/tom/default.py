"""The default model (fitted on a small seeded history, cached) and ``aseq tom fit`` (:func:`fit_main`)."""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

from aseq_marl.method.tom.config import ToMConfig
from aseq_marl.method.tom.estimation import fit
from aseq_marl.method.tom.evaluation import evaluate
from aseq_marl.method.tom.history import generate_history
from aseq_marl.method.tom.network import VERSION, ToMModel

DEFAULT_EPISODES = 240
"""episodes of the history :func:`default_model` fits on"""
DEFAULT_SEED = 0
"""seed of that history"""
_MEMO: dict[str, ToMModel] = {}


def default_model(cache_dir: str | os.PathLike | None = None, *, cfg: ToMConfig | None = None,
                  episodes: int = DEFAULT_EPISODES, seed: int = DEFAULT_SEED, use_cache: bool = True) -> ToMModel:
    """A model fitted on a small seeded default history (a few seconds; cached).

    The fitted model is memoised in-process and cached as JSON in
    ``cache_dir`` (default ``logs/tom``), named by a hash of the config,
    episodes, seed and file version; a cache file that fails validation is
    refitted and overwritten. Delete the file to refit after simulator changes.
    """
    cfg = cfg or ToMConfig()
    key_src = json.dumps({"cfg": cfg.model_fields(), "prior": cfg.prior_malicious, "episodes": episodes,
                          "seed": seed, "version": VERSION}, sort_keys=True)
    key = hashlib.sha256(key_src.encode()).hexdigest()[:12]
    model = _MEMO.get(key) if use_cache else None
    if model is None:
        path = Path(cache_dir if cache_dir is not None else Path("logs") / "tom") / f"tom_default_{key}.json"
        if use_cache and path.is_file():
            try:
                model = ToMModel.load(path)
            except ValueError:
                model = None  # a stale or damaged cache is refitted
            if model is not None and model.config.model_fields() != cfg.model_fields():
                model = None
        if model is None:
            hist = generate_history(episodes, seed, cfg=cfg)
            model = fit(hist, cfg, metadata={"source": "default_model"})
            if use_cache:
                model.save(path)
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
