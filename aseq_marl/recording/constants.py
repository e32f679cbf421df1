"""Timelines, defaults, event thresholds and colours of the recordings."""

STEP = "step"
"""sequence timeline: 0 = initial state, k = after the k-th env step"""
SIM_TIME = "sim_time"
"""duration timeline: simulated time of the state (s)"""

TRAIL_STEPS = 30
"""default trail length (states; 3 s at dt = 0.1 s)"""
HEADING_LOOKAHEAD_S = 0.5
"""the heading arrow reaches this far ahead of the front bumper at the current speed (s)"""
TTC_PLOT_CAP_S = 10.0
"""default cap of the TTC plot (s): an infinite TTC (vehicles not closing in) is drawn at the cap"""
BELIEF_THRESHOLD = 0.5
"""P(malicious) crossing this value is a text event"""
STOP_SPEED_MPS = 0.05
"""a vehicle slower than this has stopped (m/s)"""
MAP_VIEW_MAX_M = 80.0
"""the map view opens showing at most this far from the centre (m)"""
TABLE_MAX_CELLS = 400
"""the markdown bimatrix table in ``game/<a>/summary`` is written up to this many cells"""

COLORS = {
    "ego": (40, 110, 230),
    "target": (225, 50, 50),
    "road": (190, 190, 190),
    "marking": (230, 220, 120),
    "box": (140, 140, 150),
    "conflict": (255, 160, 0),
    "collision": (255, 230, 0),
    "grid": (120, 120, 120),
    "equilibrium": (60, 180, 75),
    "nearest": (255, 160, 0),
    "played": (200, 60, 200),
}
"""RGB colours; the vehicles match :mod:`envs.render`"""

_SERIES_COLORS = {
    "W_s": (230, 80, 60), "W_e": (60, 160, 230), "W_c": (90, 190, 90),
    "f_s": (230, 80, 60), "f_e": (60, 160, 230), "f_c": (90, 190, 90),
    "R_ToM": (170, 90, 220), "R_Game": (60, 170, 170), "R": (240, 240, 240),
    "p_malicious": (240, 240, 240),
}

# diagnostics with a dedicated entity; any other scalar goes to plots/extras
_KNOWN_EXTRAS = {"q_values", "p_malicious", "beliefs", "R_ToM", "R_Game", "R", "game_distance",
                 "payoff_ego", "payoff_target", "equilibria", "nearest", "played", "decision"}
_LEVELS = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")
