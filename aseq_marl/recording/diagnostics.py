"""Policy diagnostics in a recording: Q-values, beliefs, ASEQ rewards, the bimatrix game."""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np
import rerun as rr
from rerun.components import TensorDataBatch

from aseq_marl.recording.columns import _rgba, _style, _utf8, tensor_array
from aseq_marl.recording.constants import (
    _KNOWN_EXTRAS,
    _SERIES_COLORS,
    BELIEF_THRESHOLD,
    COLORS,
    TABLE_MAX_CELLS,
)
from aseq_marl.recording.extract import (
    _as_scalar,
    _numbers,
    _present,
    _Rows,
    _with_clears,
)
from aseq_marl.recording.geometry import screen


def _fmt(a: float) -> str:
    return f"{a:+.2f}" if math.isfinite(a) else str(a)


class _DiagnosticsMixin:
    """The :class:`~aseq_marl.recording.writer._Writer` methods that record ``log.extras``."""

    def diagnostics(self, agent: str) -> None:
        prefix = f"{agent}/"
        extras = {k[len(prefix):]: col for k, col in self.log.extras.items() if k.startswith(prefix)}
        if not extras:
            return
        if "q_values" in extras:
            with self.guarded(f"{agent}/q_values"):
                self.q_values(agent, _present(extras["q_values"]))
        if "p_malicious" in extras or "beliefs" in extras:
            with self.guarded(f"{agent}/p_malicious, beliefs"):
                self.beliefs(agent, extras)
        if any(k in extras for k in ("R_ToM", "R_Game", "R", "game_distance")):
            with self.guarded(f"{agent}/R_ToM, R_Game, R, game_distance"):
                self.aseq_rewards(agent, extras)
        if any(k in extras for k in ("payoff_ego", "payoff_target", "equilibria", "nearest", "played")):
            with self.guarded(f"{agent}/game"):
                self.game(agent, extras)
        if "decision" in extras:
            with self.guarded(f"{agent}/decision"):
                r = _present(extras["decision"])
                self.send(f"events/{agent}/decision", r.steps,
                          rr.TextLog.columns(text=_utf8([f"{agent}: {d}" for d in r.values]),
                                             level=_utf8(["DEBUG"] * len(r.values))))
        for name, col in extras.items():
            key = f"{agent}/{name}"
            if name in _KNOWN_EXTRAS:
                self.recorded_extras.append(key)
                continue
            r = _present(col)
            vals = [_as_scalar(x) for x in r.values]
            if not r.values or any(x is None for x in vals):
                self.skipped_extras.append(key)
                continue
            with self.guarded(key):
                self.scalars(f"plots/extras/{agent}/{name}", r.steps, vals, name, COLORS[agent])
                self.recorded_extras.append(key)

    def q_values(self, agent: str, r: _Rows) -> None:
        if not r.values:
            return
        rows = [np.asarray(q, dtype=float).reshape(-1) for q in r.values]
        abscissa = self.acc[agent]
        if all(len(q) == len(abscissa) for q in rows):
            widths = np.full(len(abscissa), 0.8 * (np.min(np.diff(abscissa)) if len(abscissa) > 1 else 1.0))
            self.rec.log(f"q_values/{agent}",
                         [TensorDataBatch(abscissa).described(rr.BarChart.descriptor_abscissa()),
                          rr.components.LengthBatch(widths).described(rr.BarChart.descriptor_widths()),
                          rr.components.ColorBatch(_rgba(COLORS[agent])).described(rr.BarChart.descriptor_color())],
                         static=True, strict=True)
        self.send(f"q_values/{agent}", r.steps,
                  [rr.ComponentColumn(rr.BarChart.descriptor_values(), TensorDataBatch(tensor_array(rows)))])

    def beliefs(self, agent: str, extras: Mapping[str, list]) -> None:
        """P(malicious), the belief of each ToM order (when several) and its 0.5 crossings."""
        if "p_malicious" in extras:
            vals = _numbers(extras["p_malicious"])
            steps = np.arange(1, len(vals) + 1)
            self.scalars(f"plots/belief/{agent}/p_malicious", steps, vals, "P(malicious)",
                         _SERIES_COLORS["p_malicious"])
            above = None
            for step, p in zip(steps, vals):
                if not math.isfinite(p):
                    continue
                now = p > BELIEF_THRESHOLD
                if above is not None and now != above:
                    word = "rises above" if now else "falls below"
                    self.events.append((int(step), "WARN" if now else "INFO",
                                        f"{agent}: P(malicious) {word} {BELIEF_THRESHOLD} ({p:.3f})"))
                above = now
        if "beliefs" in extras:
            r = _present(extras["beliefs"])
            rows = [np.asarray(b, dtype=float).reshape(-1) for b in r.values]
            k = max((len(b) for b in rows), default=0)
            if k < 2:
                return  # a single order is P(malicious) itself
            series = {f"order {j + 1}": [b[j] if j < len(b) else np.nan for b in rows] for j in range(k)}
            colors = {f"order {j + 1}": (int(90 + 150 * j / (k - 1)), 120, int(255 - 150 * j / (k - 1)))
                      for j in range(k)}
            self.scalar_group(f"plots/belief/{agent}/orders", r.steps, series, colors)

    def aseq_rewards(self, agent: str, extras: Mapping[str, list]) -> None:
        """R_ToM, R_Game and R (eq19) in one plot; the game distance in its own."""
        names = [k for k in ("R_ToM", "R_Game", "R") if k in extras]
        if names:
            series = {k: _numbers(extras[k]) for k in names}
            self.scalar_group(f"plots/aseq/{agent}", np.arange(1, len(series[names[0]]) + 1), series, _SERIES_COLORS)
        if "game_distance" in extras:
            vals = _numbers(extras["game_distance"])
            self.scalars(f"plots/game_distance/{agent}", np.arange(1, len(vals) + 1), vals, "distance", COLORS[agent])

    def game(self, agent: str, extras: Mapping[str, list]) -> None:
        """The bimatrix (two tensors) and the equilibria in acceleration space.

        Where a step has no game (e.g. the target has left) after one that
        had, a row with no instances clears the view instead of leaving the
        last game on screen.
        """
        base = f"game/{agent}"
        acc_e, acc_t = self.acc["ego"], self.acc["target"]
        grid = np.stack(np.meshgrid(acc_e, acc_t, indexing="ij"), axis=-1).reshape(-1, 2)
        self.static(f"{base}/actions", _style(("actions", tuple(acc_e), tuple(acc_t)), lambda: rr.Points2D(
            screen(grid), radii=0.06, colors=_rgba(COLORS["grid"]))))
        for name in ("payoff_ego", "payoff_target"):
            if name in extras:
                r = _present(extras[name])
                if r.values:
                    mats = [np.atleast_2d(np.asarray(m, dtype=float)) for m in r.values]
                    rows, lengths = _with_clears(r.steps, self.log.steps)
                    self.send(f"{base}/{name}", rows,
                              [rr.ComponentColumn(rr.Tensor.descriptor_data(),
                                                  TensorDataBatch(tensor_array(mats, ("ego action", "target action"))),
                                                  lengths=lengths)])
        for name, radius in (("equilibria", 0.22), ("nearest", 0.32), ("played", 0.16)):
            if name not in extras:
                continue
            r = _present(extras[name])
            if not r.values:
                continue
            pts = [np.asarray(p, dtype=float).reshape(-1, 2) for p in r.values]
            color = COLORS["equilibrium" if name == "equilibria" else name]
            self.static(f"{base}/{name}", _style(("game points", name, tuple(color), radius), lambda: rr.Points2D.from_fields(
                colors=_rgba(color), radii=[radius], labels=[name.rstrip("a")])))
            rows, present = _with_clears(r.steps, self.log.steps)
            lengths = np.zeros(len(rows), dtype=np.int64)
            lengths[present.astype(bool)] = [len(p) for p in pts]
            self.send(f"{base}/{name}", rows,
                      rr.Points2D.columns(positions=screen(np.vstack(pts))).partition(lengths))
        self.summary_documents(agent, extras)

    def summary_documents(self, agent: str, extras: Mapping[str, list]) -> None:
        n = self.log.steps
        get = {k: (extras[k] if k in extras else [None] * n) for k in
               ("decision", "equilibria", "nearest", "played", "game_distance", "payoff_ego", "payoff_target")}
        acc_e, acc_t = self.acc["ego"], self.acc["target"]
        steps, docs = [], []
        for i in range(n):
            vals = {k: (col[i] if i < len(col) else None) for k, col in get.items()}
            if all(v is None for v in vals.values()):
                continue
            lines = [f"**step {i + 1}**, t = {self.times[i + 1]:.2f} s"]
            if vals["decision"] is not None:
                lines.append(f"- decision: {vals['decision']}")
            for key in ("nearest", "played"):
                if vals[key] is not None:
                    p = np.asarray(vals[key], dtype=float).reshape(-1)
                    lines.append(f"- {key} (a_ego, a_target): ({_fmt(p[0])}, {_fmt(p[1])}) m/s^2")
            if vals["game_distance"] is not None:
                lines.append(f"- distance to the nearest equilibrium: {float(vals['game_distance']):.3f} m/s^2")
            if vals["equilibria"] is not None:
                eq = np.asarray(vals["equilibria"], dtype=float).reshape(-1, 2)
                lines.append(f"- equilibria ({len(eq)}): " + ", ".join(f"({_fmt(a)}, {_fmt(b)})" for a, b in eq))
            pe, pt = vals["payoff_ego"], vals["payoff_target"]
            if self.bimatrix_table and pe is not None and pt is not None:
                lines.append("")
                lines.extend(self._bimatrix_table(np.atleast_2d(np.asarray(pe, float)),
                                                  np.atleast_2d(np.asarray(pt, float)), acc_e, acc_t, vals["played"]))
            steps.append(i + 1)
            docs.append("\n".join(lines))
        self.send(f"game/{agent}/summary", np.asarray(steps),
                  rr.TextDocument.columns(text=_utf8(docs), media_type=_utf8(["text/markdown"] * len(docs))))

    @staticmethod
    def _bimatrix_table(pe, pt, acc_e, acc_t, played) -> list[str]:
        if pe.shape != pt.shape or pe.size > TABLE_MAX_CELLS:
            return [f"(bimatrix {pe.shape} / {pt.shape}: see the tensor views)"]
        rows_acc = acc_e if len(acc_e) == pe.shape[0] else np.arange(pe.shape[0], dtype=float)
        cols_acc = acc_t if len(acc_t) == pe.shape[1] else np.arange(pe.shape[1], dtype=float)
        bold = None
        if played is not None:
            p = np.asarray(played, dtype=float).reshape(-1)
            bold = (int(np.argmin(np.abs(rows_acc - p[0]))), int(np.argmin(np.abs(cols_acc - p[1]))))
        out = ["payoffs u_ego / u_target; rows: a_ego, columns: a_target (m/s^2); **played**", "",
               "| a_ego \\ a_target | " + " | ".join(f"{c:+g}" for c in cols_acc) + " |",
               "|---" * (len(cols_acc) + 1) + "|"]
        for r, a in enumerate(rows_acc):
            cells = []
            for c in range(len(cols_acc)):
                cell = f"{pe[r, c]:.3g} / {pt[r, c]:.3g}"
                cells.append(f"**{cell}**" if bold == (r, c) else cell)
            out.append(f"| {a:+g} | " + " | ".join(cells) + " |")
        return out
