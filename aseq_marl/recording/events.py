"""Text events of an episode (collision, passing, yielding, stops, ...) and the episode facts (``meta``)."""

from __future__ import annotations

import math

import numpy as np
import rerun as rr

from aseq_marl.recording.columns import _utf8
from aseq_marl.recording.constants import _LEVELS, STOP_SPEED_MPS
from envs.world import AGENTS


class _EventsMixin:
    """The :class:`~aseq_marl.recording.writer._Writer` methods that write events and ``meta``."""

    def step_of(self, t: float | None) -> int | None:
        if t is None:
            return None
        return int(np.argmin(np.abs(self.times - t)))

    def collision_step(self) -> int | None:
        return self.step_of(self.log.collision_time_s) if self.log.collided else None

    def episode_events(self) -> None:
        log, world = self.log, self.world
        other = {"ego": "target", "target": "ego"}
        passed = {}
        for a in AGENTS:
            v = log.vehicles[a]
            before = v["s"] < world.s_conflict[a]
            cross = np.nonzero(before[:-1] & ~before[1:])[0]
            if cross.size:
                passed[a] = int(cross[0]) + 1
                self.events.append((passed[a], "INFO", f"{a} passes the conflict point"))
            moving = v["speed"] >= STOP_SPEED_MPS
            stops = np.nonzero(moving[:-1] & ~moving[1:] & self.shown[a][1:])[0] + 1
            for k in stops:
                d = world.s_conflict[a] - v["s"][k]
                where = f"{d:.1f} m before the conflict point" if d > 0 else f"{-d:.1f} m past the conflict point"
                self.events.append((int(k), "INFO", f"{a} stops, {where}"))
            k = self.step_of(log.cleared_time_s.get(a))
            if k is not None:
                self.events.append((k, "INFO", f"{a} clears the intersection"))
        if not log.collided and passed:
            first = min(passed, key=lambda a: passed[a])
            second = other[first]
            if passed.get(second, math.inf) > passed[first]:
                self.events.append((passed[first], "INFO", f"{second} yields: {first} passes the conflict point first"))
        k = self.collision_step()
        if k is not None:
            self.events.append((k, "ERROR", f"collision at t = {self.times[k]:.2f} s"))
        if log.truncated:
            self.events.append((log.steps, "WARN", f"time-out at t = {self.times[-1]:.2f} s"))

    def text_events(self) -> None:
        last = self.log.steps
        events = [(min(max(s, 0), last), lv, t) for s, lv, t in self.events]
        events += [(last, "ERROR", p) for p in self.problems]
        events.sort(key=lambda e: e[0])  # stable: same-step events keep their order
        if not events:
            return
        levels = [lv if lv in _LEVELS else "INFO" for _, lv, _ in events]
        self.send("events", np.array([e[0] for e in events]),
                  rr.TextLog.columns(text=_utf8([e[2] for e in events]), level=_utf8(levels)))

    def meta(self) -> None:
        log = self.log
        info = {"scenario": log.scenario, "dt_s": float(log.dt_s), "steps": int(log.steps),
                "duration_s": float(self.times[-1]), "collided": bool(log.collided),
                "collision_time_s": float("nan") if log.collision_time_s is None else float(log.collision_time_s),
                "truncated": bool(log.truncated)}
        for a in AGENTS:
            t = log.cleared_time_s.get(a)
            info[f"{a}_cleared_time_s"] = float("nan") if t is None else float(t)
        doc = [f"# {log.scenario}", "",
               f"- steps: {log.steps} (dt = {log.dt_s} s, {self.times[-1]:.2f} s)",
               f"- collision: {'at t = %.2f s' % log.collision_time_s if log.collided else 'none'}",
               f"- truncated (time-out): {log.truncated}"]
        doc += [f"- {a} cleared: {log.cleared_time_s.get(a)}" for a in AGENTS]
        doc.append(f"- diagnostics recorded: {', '.join(sorted(self.recorded_extras)) or 'none'}")
        if self.skipped_extras:
            doc.append(f"- diagnostics skipped (not scalar): {', '.join(sorted(self.skipped_extras))}")
        if self.problems:
            doc.append("- problems: " + "; ".join(self.problems))
        self.static("meta", rr.AnyValues(**info))
        self.rec.log("meta", rr.TextDocument("\n".join(doc), media_type="text/markdown"), static=True, strict=True)
