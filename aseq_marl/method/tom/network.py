"""The Bayesian network (:class:`ToMModel`): CPDs, the likelihood table, pgmpy queries, JSON files,
and fitting the CPDs on a history (:func:`fit`)."""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from aseq_marl.method.tom.config import EVIDENCE_NODES, LABEL, ToMConfig
from aseq_marl.method.tom.evidence import EvidenceBins
from aseq_marl.model.config import ConfigError, EnvConfig
from aseq_marl.model.files import MAX_MODEL_BYTES, atomic_write_text, read_json
from aseq_marl.model.ops import SCALAR


def _logit(p: float) -> float:
    return math.log(p) - math.log1p(-p)


_sigmoid = SCALAR.sigmoid  # the float backend's logistic (aseq_marl.model.ops), written once


FORMAT = "aseq-tom-model"
"""value of the ``format`` field of a model file"""
VERSION = 1
"""version of the model file schema; :meth:`ToMModel.load` accepts only this one"""


def _import_pgmpy():
    """pgmpy, imported on first use (about 3 s); its own deprecation warnings silenced."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        from pgmpy.factors.discrete import TabularCPD
        from pgmpy.inference import VariableElimination
        from pgmpy.models import DiscreteBayesianNetwork
        from pgmpy.parameter_estimator import DiscreteBayesianEstimator
    return DiscreteBayesianNetwork, TabularCPD, VariableElimination, DiscreteBayesianEstimator


@dataclass(frozen=True)
class _CPD:
    """One node's conditional table, ``values[state, parent_1_state, ..., parent_k_state]``."""

    variable: str
    parents: tuple[str, ...]
    values: np.ndarray

    def as_2d(self) -> np.ndarray:
        """pgmpy's layout: ``(card, prod(parent cards))``, the last parent varying fastest."""
        return self.values.reshape(self.values.shape[0], -1)


class ToMModel:
    """A fitted first-order ToM network: CPDs, the likelihood table and the pgmpy reference.

    Build with :func:`fit` or :meth:`load`. ``posterior`` is the fast per-step
    query, ``posterior_pgmpy`` the variable-elimination reference.
    """

    def __init__(self, config: ToMConfig, cpds: Mapping[str, _CPD], *, speed_limit_mps: float,
                 metadata: Mapping[str, Any] | None = None):
        self.config = config
        self.cpds = dict(cpds)
        self.speed_limit_mps = float(speed_limit_mps)
        self.metadata = dict(metadata or {})
        self.discretiser = EvidenceBins(config, speed_limit_mps)
        self.cardinality = config.cardinality
        self.shape = tuple(self.cardinality[n] for n in EVIDENCE_NODES)
        self.log_likelihood = self._likelihood_table()
        """``log P(e | malicious = m)`` for every evidence combination, shape ``(2, *shape)``"""
        llr = self.log_likelihood[1] - self.log_likelihood[0]
        self.llr = llr
        """log-likelihood ratio ``log P(e|1) - log P(e|0)``, shape :attr:`shape`"""
        self._llr_flat = llr.ravel().tolist()
        self._strides = [int(s // llr.itemsize) for s in llr.strides]
        self._prior_logit = _logit(float(self.cpds[LABEL].values[1]))
        self._infer = None

    # -- queries --------------------------------------------------------------

    def _likelihood_table(self) -> np.ndarray:
        axes = (LABEL, *EVIDENCE_NODES)
        grid = np.indices(tuple(self.cardinality[n] for n in axes))
        idx = {n: grid[i] for i, n in enumerate(axes)}
        out = np.zeros(grid.shape[1:])
        for node in EVIDENCE_NODES:
            c = self.cpds[node]
            out += np.log(c.values[(idx[node], *(idx[p] for p in c.parents))])
        return out

    def evidence(self, ego_obs) -> tuple[int, ...]:
        """The evidence tuple of an ego observation (this model's bins and speed limit)."""
        return self.discretiser(ego_obs)

    def index(self, ev: Iterable[int]) -> int:
        """Flat index of an evidence tuple into :attr:`llr`."""
        return sum(s * e for s, e in zip(self._strides, ev))

    def log_likelihood_ratio(self, ev) -> float:
        """``log P(e | malicious) - log P(e | lawful)`` from the table."""
        return self._llr_flat[self.index(ev)]

    @property
    def prior(self) -> float:
        """The root CPD ``P(malicious = 1)``."""
        return float(self.cpds[LABEL].values[1])

    def posterior(self, ev) -> float:
        """``P(malicious | e)`` for one step from the precomputed table (~1 µs)."""
        return _sigmoid(self._prior_logit + self._llr_flat[self.index(ev)])

    def posterior_table(self) -> np.ndarray:
        """``P(malicious | e)`` for every evidence combination, shape :attr:`shape`."""
        z = self._prior_logit + self.llr
        return 0.5 * (1.0 + np.tanh(0.5 * z))

    def network(self):
        """The pgmpy ``DiscreteBayesianNetwork`` with this model's CPDs."""
        DiscreteBayesianNetwork, TabularCPD, _, _ = _import_pgmpy()
        net = DiscreteBayesianNetwork(list(self.config.edges))
        states = {n: list(range(k)) for n, k in self.cardinality.items()}
        cpds = []
        for node in (LABEL, *EVIDENCE_NODES):
            c = self.cpds[node]
            cpds.append(TabularCPD(node, self.cardinality[node], c.as_2d().tolist(),
                                   evidence=list(c.parents) or None,
                                   evidence_card=[self.cardinality[p] for p in c.parents] or None,
                                   state_names={n: states[n] for n in (node, *c.parents)}))
        net.add_cpds(*cpds)
        net.check_model()
        return net

    def posterior_pgmpy(self, ev) -> float:
        """``P(malicious | e)`` by pgmpy variable elimination (the reference, ~0.3 ms)."""
        if self._infer is None:
            _, _, VariableElimination, _ = _import_pgmpy()
            self._infer = VariableElimination(self.network())
        e = {n: int(s) for n, s in zip(EVIDENCE_NODES, ev)}
        f = self._infer.query([LABEL], evidence=e, show_progress=False)
        return float(f.values[f.state_names[LABEL].index(1)])

    def with_config(self, cfg: ToMConfig) -> "ToMModel":
        """The same network with other runtime settings (``order``, ``epsilon``, filter fields).

        The network fields (bins, structure, prior) must be unchanged."""
        if cfg.model_fields() != self.config.model_fields() or cfg.prior_malicious != self.config.prior_malicious:
            raise ValueError("with_config: the bins, structure or prior differ from the fitted model's; refit instead")
        return ToMModel(cfg, self.cpds, speed_limit_mps=self.speed_limit_mps, metadata=self.metadata)

    # -- files ----------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The JSON document :meth:`save` writes."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "config": self.config.to_dict(),
            "speed_limit_mps": self.speed_limit_mps,
            "nodes": {n: list(range(self.cardinality[n])) for n in (LABEL, *EVIDENCE_NODES)},
            "edges": [list(e) for e in self.config.edges],
            "cpds": [{"variable": n, "parents": list(self.cpds[n].parents),
                      "values": self.cpds[n].as_2d().tolist()} for n in (LABEL, *EVIDENCE_NODES)],
            "metadata": self.metadata,
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model as JSON, atomically (temp file in the same folder + ``os.replace``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(self.to_dict(), indent=1, allow_nan=False)
        atomic_write_text(path, text)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ToMModel":
        """Read and validate a model file; any problem raises :class:`ValueError` naming it."""
        path = Path(path)
        try:  # at most MAX_MODEL_BYTES; a FIFO or device refused unread; a repeated key is an error
            doc = read_json(path, limit=MAX_MODEL_BYTES, what="ToM model file", error=ValueError)
        except OSError as exc:
            raise ValueError(f"ToM model file {str(path)!r} cannot be read: {exc}") from None
        try:
            return cls.from_dict(doc)
        except ValueError as exc:
            raise ValueError(f"ToM model file {str(path)!r}: {exc}") from None

    @classmethod
    def from_dict(cls, doc: Any) -> "ToMModel":
        """Validate a parsed model document (see :meth:`to_dict`)."""
        if not isinstance(doc, dict):
            raise ValueError(f"top level must be a JSON object, got {type(doc).__name__}")
        required = ("format", "version", "config", "speed_limit_mps", "nodes", "edges", "cpds", "metadata")
        for key in required:
            if key not in doc:
                raise ValueError(f"missing field {key!r}")
        unknown = sorted(set(doc) - set(required))
        if unknown:
            raise ValueError(f"unknown field {unknown[0]!r}")
        if doc["format"] != FORMAT:
            raise ValueError(f"field 'format' is {doc['format']!r}, expected {FORMAT!r}")
        if isinstance(doc["version"], bool) or doc["version"] != VERSION:
            raise ValueError(f"field 'version' is {doc['version']!r}; this code reads version {VERSION} only")
        if not isinstance(doc["config"], dict):
            raise ValueError("field 'config' must be an object")
        try:
            cfg = ToMConfig.from_dict(doc["config"])
        except (ConfigError, TypeError) as exc:
            raise ValueError(f"field 'config': {exc}") from None
        vlim = doc["speed_limit_mps"]
        if isinstance(vlim, bool) or not isinstance(vlim, (int, float)) or not (math.isfinite(vlim) and vlim > 0):
            raise ValueError(f"field 'speed_limit_mps' must be a positive number, got {vlim!r}")
        if not isinstance(doc["metadata"], dict):
            raise ValueError("field 'metadata' must be an object")
        card = cfg.cardinality
        want_nodes = {n: list(range(card[n])) for n in (LABEL, *EVIDENCE_NODES)}
        if doc["nodes"] != want_nodes:
            raise ValueError(f"field 'nodes' does not match the config's bins: got {doc['nodes']!r}, "
                             f"expected {want_nodes!r}")
        if doc["edges"] != [list(e) for e in cfg.edges]:
            raise ValueError(f"field 'edges' does not match structure {cfg.structure!r}: got {doc['edges']!r}")
        parents = {n: sorted(a for a, b in cfg.edges if b == n) for n in (LABEL, *EVIDENCE_NODES)}
        raw = doc["cpds"]
        if not isinstance(raw, list):
            raise ValueError("field 'cpds' must be a list")
        cpds: dict[str, _CPD] = {}
        for i, c in enumerate(raw):
            where = f"cpds[{i}]"
            if not isinstance(c, dict) or set(c) != {"variable", "parents", "values"}:
                raise ValueError(f"{where} must be an object with exactly 'variable', 'parents', 'values'")
            node = c["variable"]
            where = f"cpds[{i}] ({node!r})"
            if node not in card:
                raise ValueError(f"{where}: unknown variable (known: {', '.join(card)})")
            if node in cpds:
                raise ValueError(f"{where}: variable appears twice")
            if not isinstance(c["parents"], list) or sorted(c["parents"]) != parents[node] \
                    or len(set(c["parents"])) != len(c["parents"]):
                raise ValueError(f"{where}: parents {c['parents']!r} do not match the structure "
                                 f"(expected {parents[node]!r})")
            par = tuple(c["parents"])
            shape = (card[node], *(card[p] for p in par))
            flat_shape = (shape[0], int(np.prod(shape[1:], dtype=int)))
            try:
                vals = np.array(c["values"], dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{where}: 'values' must be a 2-D list of numbers") from None
            if vals.shape != flat_shape:
                raise ValueError(f"{where}: 'values' has shape {vals.shape}, expected {flat_shape} "
                                 f"({node} states x parent combinations)")
            if not np.isfinite(vals).all():
                raise ValueError(f"{where}: 'values' contains a non-finite number")
            if (vals <= 0).any() or (vals > 1).any():
                raise ValueError(f"{where}: probabilities must lie in (0, 1]; min {vals.min()}, max {vals.max()}")
            sums = vals.sum(axis=0)
            bad = np.nonzero(np.abs(sums - 1.0) > 1e-9)[0]
            if bad.size:
                raise ValueError(f"{where}: probabilities of parent combination {int(bad[0])} sum to "
                                 f"{sums[bad[0]]!r}, not 1")
            cpds[node] = _CPD(node, par, vals.reshape(shape))
        missing = [n for n in (LABEL, *EVIDENCE_NODES) if n not in cpds]
        if missing:
            raise ValueError(f"field 'cpds' has no table for {missing[0]!r}")
        if abs(float(cpds[LABEL].values[1]) - cfg.prior_malicious) > 1e-12:
            raise ValueError(f"cpd {LABEL!r} gives P(malicious) = {float(cpds[LABEL].values[1])!r} but "
                             f"config.prior_malicious is {cfg.prior_malicious!r}")
        return cls(cfg, cpds, speed_limit_mps=float(vlim), metadata=doc["metadata"])

    def __repr__(self) -> str:
        return (f"ToMModel(structure={self.config.structure!r}, shape={self.shape}, "
                f"n_rows={self.metadata.get('n_rows')}, seed={self.metadata.get('seed')})")


def fit(history_df, cfg: ToMConfig | None = None, *, speed_limit_mps: float | None = None,
        metadata: Mapping[str, Any] | None = None) -> ToMModel:
    """Fit the evidence CPDs on a history (:func:`generate_history`) with pgmpy.

    Uses ``pgmpy.parameter_estimator.DiscreteBayesianEstimator`` (the
    successor of ``pgmpy.estimators.BayesianEstimator`` in pgmpy 1.1) with the
    config's ``prior_type`` and ``equivalent_sample_size``, all states of every
    node declared (so unseen states get the prior's pseudo counts). The root
    CPD is set to ``cfg.prior_malicious``; the history's class balance is
    recorded in the metadata as ``label_fraction``.
    """
    DiscreteBayesianNetwork, TabularCPD, _, DiscreteBayesianEstimator = _import_pgmpy()
    cfg = cfg or ToMConfig()
    nodes = (LABEL, *EVIDENCE_NODES)
    missing = [n for n in nodes if n not in history_df.columns]
    if missing:
        raise ValueError(f"history has no column {missing[0]!r} (needs {', '.join(nodes)})")
    if len(history_df) == 0:
        raise ValueError("history is empty")
    data = history_df[list(nodes)].astype(np.int64)
    card = cfg.cardinality
    for n in nodes:
        lo, hi = int(data[n].min()), int(data[n].max())
        if lo < 0 or hi >= card[n]:
            raise ValueError(f"history column {n!r} has states in [{lo}, {hi}] but the config gives "
                             f"{card[n]} states; was it generated with other bins?")
    if data[LABEL].nunique() < 2:
        raise ValueError("history must contain both lawful (0) and malicious (1) rows")
    if speed_limit_mps is None:
        speed_limit_mps = history_df.attrs.get("speed_limit_mps", EnvConfig().world.speed_limit_mps)
    states = {n: list(range(card[n])) for n in nodes}
    net = DiscreteBayesianNetwork(list(cfg.edges))
    est = DiscreteBayesianEstimator(state_names=states, prior_type=cfg.prior_type,
                                    equivalent_sample_size=cfg.equivalent_sample_size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        net.fit(data, estimator=est)
    cpds: dict[str, _CPD] = {}
    for node in EVIDENCE_NODES:
        c = net.get_cpds(node)
        par = tuple(c.variables[1:])
        for v in (node, *par):
            if list(c.state_names[v]) != states[v]:
                raise RuntimeError(f"pgmpy returned states {c.state_names[v]} for {v!r}")
        vals = np.asarray(c.get_values(), dtype=float).reshape(card[node], *(card[p] for p in par))
        cpds[node] = _CPD(node, par, vals)
    p = cfg.prior_malicious
    cpds[LABEL] = _CPD(LABEL, (), np.array([1.0 - p, p]))
    meta = {"n_rows": int(len(data)), "label_fraction": float(data[LABEL].mean()),
            "created_by": "aseq_marl.method.tom.fit"}
    for k in ("seed", "n_episodes"):
        if k in history_df.attrs:
            meta[k] = history_df.attrs[k]
    try:
        import pgmpy
        meta["pgmpy_version"] = pgmpy.__version__
    except Exception:  # pragma: no cover - metadata only
        pass
    meta.update(metadata or {})
    return ToMModel(cfg, cpds, speed_limit_mps=speed_limit_mps, metadata=meta)
