"""Rerun recordings of episodes: one ``.rrd`` file per episode (GitHub issue #4).

:func:`record_episode` turns an :class:`aseq_marl.episode.EpisodeLog` into a
complete rerun recording: the road map with both vehicles moving on it, time
series of everything the episode logged, the ego's Q-values as a bar chart,
the payoff bimatrix and its equilibria, and text events. It is batched: every
entity's per-step data is built as Arrow columns (never ``rr.log`` per step),
each entity becomes one chunk, and one ``rr.send_chunks`` sends them (see "Cost"
below)::

    from aseq_marl.episode import run_episode
    from aseq_marl.recording import record_episode

    log = run_episode(env, {"ego": policy})
    record_episode(log, env.world, "logs/run/episode_0000.rrd")                      # opens alone
    record_episode(log, env.world, "logs/run/rrd/episode_0000.rrd", blueprint="shared")  # a folder's

:class:`EpisodeRecorder` records *while* an episode runs and still writes a
complete file (with an ``exception`` event) when the episode raises;
:func:`summarize_recording` reads a file back (``aseq replay --print``);
:func:`aseq_marl.bench.bench_recording` (``aseq bench recording``) measures the cost. Open a file with
``aseq replay PATH`` (:mod:`aseq_marl.replay`) or ``rerun PATH``.

:func:`record_traffic_episode` (:mod:`aseq_marl.recording.traffic`) records a traffic episode
(:func:`aseq_marl.episode.run_traffic_episode`, any number of vehicles) with a layout of its
own: the junction, every vehicle with its label, trail and route, speeds, beliefs about the
targets, collisions; its module docstring lists the entities. Everything below describes the
duel recordings of :func:`record_episode`.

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
by its static ``SeriesLines``). The series are ordered by how many rows they
have, most first, and a row where some are missing holds only the others:
rerun draws a missing *trailing* instance as a break in that series (never
a NaN, whose drawing is not defined). So ``plots/speed`` has a row of two
values while both vehicles are on the map and of one (the vehicle still
there, the first series) after the other left. Should the missing values of
a row not be the last ones in that order (or the first row not be
complete: the viewer counts the series on it), each series gets its own
entity ``<path>/<name>`` instead. :func:`series` reads any of these back as
``{name: (steps, values)}``.

=================================  ===========  ================================================
entity                             archetype    content
=================================  ===========  ================================================
``meta``                           AnyValues,   (static) scenario, dt, steps, outcome, recorded
                                   TextDocument and skipped extras, where the blueprint is
                                                (``blueprint``: ``embedded``, ``none`` or the
                                                shared ``.rbl``'s name)
``world/map``                      LineStrips2D (static) one batch of strips, in drawing order: the
                                   + Points2D   road edges of the four arms, the centre lines between
                                                the two directions, the intersection box ``|x|,|y| <= w``,
                                                each vehicle's planned path, the closed outline where
                                                both bodies sweep (conflict zone); and the conflict
                                                point (where the two paths cross), labelled
``world/<a>``                      LineStrips2D per state two strips: the closed oriented 4.5 m x
                                   + Arrows2D   1.8 m outline, then the trail (the last ``trail_steps``
                                                centre positions); the heading arrow from the centre,
                                                length ``L/2 + v * HEADING_LOOKAHEAD_S``, labelled ``<a>``
``world/collision``                Points2D     the collision, at its step
``plots/speed``                    Scalars x2   speed (m/s) of each vehicle (series ``ego``,
                                                ``target``), state rows
``plots/accel``                    Scalars x2   acceleration (m/s^2) of each vehicle, state rows
``plots/distance``                 Scalars      centre-to-centre distance (m)
``plots/ttc``                      Scalars x2   each vehicle's TTC (s), eq8, shown capped at ``ttc_cap_s``
``plots/weights``                  Scalars x6   payoff weights W_s, W_e, W_c (eq13, eq14) of each
                                                vehicle (series ``W_s (ego)``, ...; the target's paler)
``plots/parts``                    Scalars x6   payoff parts f_s, f_e, f_c (eq9-eq12), the same way
``plots/payoff``                   Scalars x2   each agent's payoff U (eq5)
``plots/reward``                   Scalars x2   each agent's env reward (U + collision reward)
``plots/belief/<a>``               Scalars xk   the belief panel: P(malicious) (eq18), then the belief
                                                of each ToM order 1..k (when k > 1; an order equal
                                                to P(malicious) names it instead of a line of its own)
``plots/aseq/<a>``                 Scalars x3   R_ToM, R_Game, R: the ASEQ reward (eq19)
``plots/game_distance/<a>``        Scalars      distance to the nearest equilibrium (m/s^2)
``plots/extras/<a>/<key>``         Scalars      any other scalar diagnostic
``q_values/<a>``                   BarChart     Q-value per action; abscissa = the action's
                                                acceleration (m/s^2)
``game/<a>/payoff_ego|_target``    Tensor       the payoff bimatrix (ego actions x target actions)
``game/<a>/actions``               Points2D     (static) all joint actions in acceleration space
``game/<a>/points``                Points2D     per step, labelled and coloured by kind: the nearest
                                                equilibrium (the larger disc), the equilibria
                                                (a_ego, a_target), any number, and the joint action
                                                played
``game/<a>/summary``               TextDocument markdown: decision, equilibria (and the bimatrix
                                                table with ``bimatrix_table=True``)
``events``                         TextLog      collision, conflict point passed, yielding,
                                                stops, clearing, P(malicious) crossing 0.5,
                                                time-out, exceptions, recording problems; and
                                                ``<a>: <decision>`` every step (level DEBUG)
=================================  ===========  ================================================

Every entity is one chunk (rerun's cost is per chunk): ``world/<a>`` has a
row for every state, empty once the vehicle has left the map (the viewer
clears it); its style (colours, radii, label, draw order), and that of
``world/collision``, the plots (series names, colours, widths) and the
Q-value bars (abscissa), is in every row of the entity's one chunk rather
than in a static chunk of its own (the 2D and bar views read each component
at the time cursor; the time series view reads the names of the first row
and a colour per point, so they draw the same). :func:`style_of` reads a
style back either way. The only static entities are ``world/map``,
``game/<a>/actions``, ``meta`` and the recording's properties (name, start
time) in one ``/__properties`` chunk. The ``game/...``
entities get one empty row after the last step with a game (the target has
left), so the views do not keep showing a finished game.

Coordinates: rerun's 2D views draw y downward (rerun-io/rerun#1387), so the
2D entities (``world/...``, ``game/...``) are stored with y negated
(:func:`screen`): world ``(x, y)`` is logged as ``(x, -y)`` and the map shows
north up; in the game view a target acceleration ``a_t`` is logged as
``-a_t``. Time series are logged unchanged.

Blueprint (``record_episode(..., blueprint=)``): embedded in the file by default, so one
file opens with its layout alone; ``"shared"`` (what ``aseq eval --record`` and ``aseq train
--record-every`` write) puts it in a ``.rbl`` beside the files instead, one per layout and
folder, content-addressed (:func:`writer.shared_blueprint_name`), and names it in ``meta``;
``aseq replay FILE`` opens the file with it, and ``rerun DIR/*.rrd DIR/*.rbl`` opens a folder
(rerun pairs a blueprint with every recording of its application id). The layout: the viewer opens on three columns, the map (framed ``MAP_VIEW_MAX_M`` = 30 m
either side of the conflict point, :func:`map_view_range`) over the event log;
speed, acceleration, TTC and P(malicious) over tabs of the ASEQ rewards,
payoff weights, payoffs and distances; the Q-value bar chart over tabs of the
game (equilibria in acceleration space, both payoff matrices, the step's
summary) and the episode facts. ``plots/reward`` and ``plots/parts`` are
recorded without a view of their own (add one in the viewer). Recordings
written before this layout (``world/<a>/outline``, ``plots/weights/<a>``,
``events/<a>/decision``, ...) still open and read back; their views follow
that older blueprint.

Cost
----
A short episode's file costs mostly per file, not per step (docs/benchmarks.md, "Recording
cost"): rerun's native side charges per chunk (converting, encoding, the footer's manifest) and
our side per entity, so the layout keeps chunks few (one per entity, one plot entity per
quantity, styles in the rows) and every part that is the same across files is built once per
process: the map's and the styles' chunks (:class:`columns.ChunkBatches`), the Arrow fields,
list offsets, trail layouts and tensor headers of a given episode length, and the blueprint's
chunks (:func:`writer.blueprint_chunks`, from rerun's own ``Blueprint.save``, fed to one
blueprint stream per layout by :func:`writer.send_blueprint`, so files of one layout carry the
same blueprint, same content and id). Each entity becomes one chunk through rerun's
``Chunk.from_columns``, and one ``rr.send_chunks`` sends them. An embedded blueprint (48 chunks)
is about a fifth of a short episode's file cost, which is why a folder of episodes shares one.

BarChart and Tensor columns: one ``TensorData`` per row cannot go through
``BarChart.columns(values=<2-D array>)`` (rerun reads a 2-D array as one 2-D
tensor, warns and drops it); :func:`tensor_array` builds the Arrow column of
one 1-D (or 2-D) tensor per row directly, and the tests read it back.
"""

from __future__ import annotations

from aseq_marl.recording.columns import tensor_array
from aseq_marl.recording.reader import (
    EntityData,
    format_summary,
    read_recording,
    series,
    style_of,
    summarize_recording,
)
from aseq_marl.recording.recorder import EpisodeRecorder, RecordingWriteError, record_episode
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
from aseq_marl.recording.traffic import belief_series, record_traffic_episode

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
    "RecordingWriteError",
    "conflict_zone",
    "format_summary",
    "map_view_range",
    "outlines",
    "read_recording",
    "belief_series",
    "record_episode",
    "record_traffic_episode",
    "road_lines",
    "screen",
    "series",
    "style_of",
    "summarize_recording",
    "tensor_array",
]
