"""Rerun recordings of episodes: one ``.rrd`` file per episode (GitHub issue #4).

:func:`record_episode` turns an :class:`aseq_marl.episode.EpisodeLog` into a
complete rerun recording: the road map with both vehicles moving on it, time
series of everything the episode logged, the ego's Q-values as a bar chart,
the payoff bimatrix and its equilibria, and text events. It is batched: every
entity's per-step data is built as columns and sent with one
``rr.send_columns`` call at the end, never ``rr.log`` per step::

    from aseq_marl.episode import run_episode
    from aseq_marl.recording import record_episode

    log = run_episode(env, {"ego": policy})
    record_episode(log, env.world, "logs/run/episode_0000.rrd")

:class:`EpisodeRecorder` records *while* an episode runs and still writes a
complete file (with an ``exception`` event) when the episode raises;
:func:`summarize_recording` reads a file back (``aseq replay --print``);
:func:`aseq_marl.bench.bench_recording` (``aseq bench recording``) measures the cost. Open a file with
``aseq replay PATH`` (:mod:`aseq_marl.replay`) or ``rerun PATH``.

Timelines
---------
``step`` (sequence): 0 is the initial state, ``k`` the state after the
``k``-th env step. ``sim_time`` (duration): ``EpisodeLog.time_s`` of that
state. Per-step quantities (reward parts, policy diagnostics) exist from
step 1: ``EpisodeLog.extras[key][i]`` is logged at step ``i + 1``, the step
whose ``after_step`` produced it.

Entity layout
-------------
``<a>`` is an agent (``ego``, ``target``). Rows whose value is missing
(``None`` or NaN, e.g. a vehicle's parts after it left the map) are left out.
"Scalars xn" is one entity with n series (one Scalars instance each, named
by its static ``SeriesLines``); should some of them be missing where others
are not, each gets its own entity ``<path>/<name>`` instead.

=================================  ===========  ================================================
entity                             archetype    content
=================================  ===========  ================================================
``meta``                           AnyValues,   (static) scenario, dt, steps, outcome, recorded
                                   TextDocument and skipped extras
``world/road``                     LineStrips2D (static) road edges of the four arms
``world/lane_markings``            LineStrips2D (static) centre lines between the two directions
``world/box``                      LineStrips2D (static) the intersection box ``|x|,|y| <= w``
``world/paths/<a>``                LineStrips2D (static) the vehicle's planned path
``world/conflict_point``           Points2D     (static) where the two paths cross
``world/conflict_zone``            LineStrips2D (static) closed outline where both bodies sweep
``world/<a>/outline``              LineStrips2D closed oriented 4.5 m x 1.8 m rectangle per state
``world/<a>/heading``              Arrows2D     from the centre along the heading, length
                                                ``L/2 + v * HEADING_LOOKAHEAD_S``
``world/<a>/trail``                LineStrips2D the last ``trail_steps`` centre positions
``world/collision``                Points2D     the collision, at its step
``plots/speed/<a>``                Scalars      speed (m/s), state rows
``plots/accel/<a>``                Scalars      acceleration (m/s^2), state rows
``plots/distance``                 Scalars      centre-to-centre distance (m)
``plots/ttc/<a>``                  Scalars      TTC (s), eq8, shown capped at ``ttc_cap_s``
``plots/weights/<a>``              Scalars x3   payoff weights W_s, W_e, W_c (eq13, eq14)
``plots/parts/<a>``                Scalars x3   payoff parts f_s, f_e, f_c (eq9-eq12)
``plots/payoff/<a>``               Scalars      each agent's payoff U (eq5)
``plots/reward/<a>``               Scalars      env reward (U + collision reward)
``plots/belief/<a>``               Scalars xk   the belief panel: P(malicious) (eq18), then the belief
                                                of each ToM order 1..k (when k > 1; an order equal
                                                to P(malicious) names it instead of a line of its own)
``plots/aseq/<a>``                 Scalars x3   R_ToM, R_Game, R: the ASEQ reward (eq19)
``plots/game_distance/<a>``        Scalars      distance to the nearest equilibrium (m/s^2)
``plots/extras/<a>/<key>``         Scalars      any other scalar diagnostic
``q_values/<a>``                   BarChart     Q-value per action; abscissa (static) = the
                                                action's acceleration (m/s^2)
``game/<a>/payoff_ego|_target``    Tensor       the payoff bimatrix (ego actions x target actions)
``game/<a>/actions``               Points2D     (static) all joint actions in acceleration space
``game/<a>/equilibria``            Points2D     equilibria (a_ego, a_target), any number per step
``game/<a>/nearest``               Points2D     the nearest equilibrium
``game/<a>/played``                Points2D     the joint action played
``game/<a>/summary``               TextDocument markdown: decision, equilibria (and the bimatrix
                                                table with ``bimatrix_table=True``)
``events``                         TextLog      collision, conflict point passed, yielding,
                                                stops, clearing, P(malicious) crossing 0.5,
                                                time-out, exceptions, recording problems
``events/<a>/decision``            TextLog      the decision taken, every step (level DEBUG)
=================================  ===========  ================================================

The ``world/<a>/...`` entities have a row for every state; once the vehicle
has left the map the rows are empty (the viewer clears it). The ``game/...``
entities get one empty row after the last step with a game (the target has
left), so the views do not keep showing a finished game.

Coordinates: rerun's 2D views draw y downward (rerun-io/rerun#1387), so the
2D entities (``world/...``, ``game/...``) are stored with y negated
(:func:`screen`): world ``(x, y)`` is logged as ``(x, -y)`` and the map shows
north up; in the game view a target acceleration ``a_t`` is logged as
``-a_t``. Time series are logged unchanged.

Blueprint: the viewer opens on three columns, the map (framed ``MAP_VIEW_MAX_M`` = 30 m
either side of the conflict point, :func:`map_view_range`) over the event log;
speed, acceleration, TTC and P(malicious) over tabs of the ASEQ rewards,
payoff weights, payoffs and distances; the Q-value bar chart over tabs of the
game (equilibria in acceleration space, both payoff matrices, the step's
summary) and the episode facts. ``plots/reward`` and ``plots/parts`` are
recorded without a view of their own (add one in the viewer).

BarChart and Tensor columns: one ``TensorData`` per row cannot go through
``BarChart.columns(values=<2-D array>)`` (rerun reads a 2-D array as one 2-D
tensor, warns and drops it); :func:`tensor_array` builds the Arrow column of
one 1-D (or 2-D) tensor per row directly, and the tests read it back.
"""

from __future__ import annotations

from aseq_marl.recording.columns import tensor_array
from aseq_marl.recording.reader import EntityData, format_summary, read_recording, series, summarize_recording
from aseq_marl.recording.recorder import EpisodeRecorder, record_episode
from aseq_marl.recording.scene import (
    BELIEF_THRESHOLD,
    COLORS,
    HEADING_LOOKAHEAD_S,
    MAP_VIEW_MAX_M,
    SIM_TIME,
    STEP,
    STOP_SPEED_MPS,
    TABLE_MAX_CELLS,
    TRAIL_STEPS,
    TTC_PLOT_CAP_S,
    conflict_zone,
    map_view_range,
    outlines,
    road_lines,
    screen,
)

__all__ = [
    "BELIEF_THRESHOLD",
    "COLORS",
    "HEADING_LOOKAHEAD_S",
    "MAP_VIEW_MAX_M",
    "SIM_TIME",
    "STEP",
    "STOP_SPEED_MPS",
    "TABLE_MAX_CELLS",
    "TRAIL_STEPS",
    "TTC_PLOT_CAP_S",
    "EntityData",
    "EpisodeRecorder",
    "conflict_zone",
    "format_summary",
    "map_view_range",
    "outlines",
    "read_recording",
    "record_episode",
    "road_lines",
    "screen",
    "series",
    "summarize_recording",
    "tensor_array",
]
