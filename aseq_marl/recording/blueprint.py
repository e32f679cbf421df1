"""The viewer layout a recording opens with (see the package docstring, "Blueprint")."""

from __future__ import annotations

import numpy as np
import rerun.blueprint as rrb

from aseq_marl.recording.constants import MAP_VIEW_MAX_M, SIM_TIME
from envs.world import AGENTS


class _BlueprintMixin:
    """The :class:`~aseq_marl.recording.writer._Writer` method that builds the blueprint."""

    def blueprint(self) -> rrb.Blueprint:
        have = set(self.entities)

        def under(prefix: str) -> bool:
            return any(p == prefix or p.startswith(prefix + "/") for p in have)

        def plot(name: str, origin: str, y_range=None) -> rrb.TimeSeriesView:
            axis = rrb.ScalarAxis(range=y_range) if y_range is not None else None
            return rrb.TimeSeriesView(name=name, origin=origin, axis_y=axis)

        # wide enough that both vehicles are in view at the start, at most MAP_VIEW_MAX_M
        start = [abs(self.log.vehicles[a][c][0]) for a in AGENTS for c in ("x", "y")]
        view = float(np.clip(max(start) + 6.0, 4 * self.world.half_box, MAP_VIEW_MAX_M))
        map_view = rrb.Spatial2DView(name="map", origin="world",
                                     visual_bounds=rrb.VisualBounds2D(x_range=[-view, view], y_range=[-view, view]))
        left = rrb.Vertical(map_view, rrb.TextLogView(name="events", origin="events"), row_shares=[3, 1])
        main = [plot("speed (m/s)", "plots/speed"), plot("acceleration (m/s^2)", "plots/accel"),
                plot(f"TTC (s, capped at {self.ttc_cap_s:g})", "plots/ttc", [0.0, self.ttc_cap_s])]
        if under("plots/belief/ego"):
            main.append(plot("P(malicious) and beliefs (ego)", "plots/belief/ego", [0.0, 1.0]))
        # plots/reward and plots/parts are in the recording but not in a view (add one in the viewer)
        more = [plot("payoff weights W_s, W_e, W_c (ego)", "plots/weights/ego"), plot("payoff U", "plots/payoff"),
                plot("distance (m)", "plots/distance")]
        if under("plots/aseq/ego"):
            more.insert(0, plot("R_ToM, R_Game, R (ego)", "plots/aseq/ego"))
        for prefix, name in (("plots/game_distance", "distance to the nearest equilibrium (m/s^2)"),
                             ("plots/extras", "other diagnostics")):
            if under(prefix):
                more.append(plot(name, prefix))
        middle = rrb.Vertical(*main, rrb.Tabs(*more), row_shares=[1] * len(main) + [1.3])
        right: list = []
        for a in AGENTS:
            if under(f"q_values/{a}"):
                right.append(rrb.BarChartView(name=f"Q-values ({a}) over a (m/s^2)", origin=f"q_values/{a}"))
        games = []
        for a in AGENTS:
            base = f"game/{a}"
            if not under(base):
                continue
            span = float(max(np.abs(self.acc["ego"]).max(), np.abs(self.acc["target"]).max())) + 1.0
            games.append(rrb.Spatial2DView(
                name=f"equilibria ({a}): x = a_ego, up = a_target", origin=base,
                contents=[f"{base}/actions", f"{base}/equilibria", f"{base}/nearest", f"{base}/played"],
                visual_bounds=rrb.VisualBounds2D(x_range=[-span, span], y_range=[-span, span])))
            for name in ("payoff_ego", "payoff_target"):
                if f"{base}/{name}" in have:
                    games.append(rrb.TensorView(name=f"{name} ({a})", origin=f"{base}/{name}"))
            if f"{base}/summary" in have:
                games.append(rrb.TextDocumentView(name=f"game ({a})", origin=f"{base}/summary"))
        if games:
            right.append(rrb.Tabs(*games))
        right.append(rrb.TextDocumentView(name="episode", origin="meta"))
        layout = rrb.Horizontal(left, middle, rrb.Vertical(*right), column_shares=[2.2, 2.0, 1.6])
        return rrb.Blueprint(layout, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                             rrb.TimePanel(state="expanded", timeline=SIM_TIME))
