"""The default model (fitted on a small seeded history, cached) and ``aseq tom fit`` (:func:`fit_main`)."""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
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
    try:
        data = path.read_bytes()
        expected = path.with_suffix(".sha256").read_text().strip()
    except OSError:
        return None
    if _digest(data) != expected:
        return None  # damaged, half written or edited: refit
    try:
        model = ToMModel.from_dict(json.loads(data))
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
        tmp = path.with_suffix(f".sha256.{os.getpid()}.tmp")
        tmp.write_text(digest + "\n")
        os.replace(tmp, path.with_suffix(".sha256"))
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
    the fit config (network fields, prior, episodes, seed, file version). What is
    loaded is verified — the file's SHA-256 against its ``.sha256`` companion, the
    hash key in its metadata, its network fields — and refitted (and rewritten)
    when anything fails; an unwritable cache (read-only, no home) only costs the
    refit. Delete the folder to refit after simulator changes.
    """
    cfg = cfg or ToMConfig()
    key_src = json.dumps({"cfg": cfg.model_fields(), "prior": cfg.prior_malicious, "episodes": episodes,
                          "seed": seed, "version": VERSION}, sort_keys=True)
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
