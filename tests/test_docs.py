"""Documents that stay true: every ``SPEC §n`` citation names a section of docs/spec.md, and the
envs' docstring tables state the spaces the envs have."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CITATION = re.compile(r"SPEC §(\d+)")


def spec_sections() -> set[str]:
    return set(re.findall(r"^## (\d+)\. ", (ROOT / "docs" / "spec.md").read_text(), flags=re.M))


def citing_files() -> list[Path]:
    files = [p for pkg in ("aseq_marl", "agents", "envs", "tests") for p in (ROOT / pkg).rglob("*.py")]
    return files + sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]


def test_every_spec_citation_resolves():
    sections = spec_sections()
    assert sections == {str(i) for i in range(1, 8)}
    cited, missing = 0, []
    for f in citing_files():
        for m in CITATION.finditer(f.read_text(encoding="utf-8")):
            cited += 1
            if m.group(1) not in sections:
                missing.append(f"{f.relative_to(ROOT)}: SPEC §{m.group(1)}")
    assert cited > 40 and not missing, missing


def docstring_table(module) -> dict[str, str]:
    rows = re.findall(r"^\| ([^|]+?) \| (.+?) \|$", module.__doc__, flags=re.M)
    return {k.strip(): v.strip() for k, v in rows}


def describe_discrete(accelerations) -> str:
    a = list(accelerations)
    step = a[1] - a[0]
    fmt = (lambda x: f"{x:+g}" if x > 0 else f"{x:g}")
    return f"Discrete({len(a)}): {fmt(a[0])}, {fmt(a[1])}, ..., {fmt(a[-1])} m/s^2" if np.allclose(np.diff(a), step) else ""


@pytest.mark.parametrize("name", ["intersection", "roundabout"])
def test_the_env_docstring_states_the_envs_spaces(name):
    import importlib
    mod = importlib.import_module(f"envs.{name}")
    env = importlib.import_module(f"envs.{name}_v0").parallel_env()
    table = docstring_table(mod)
    values = table["Action values"]
    for agent in env.possible_agents:
        space = env.action_space(agent)
        assert f"{agent} {describe_discrete(env.accelerations(agent))}" in values, (agent, values)
        assert space.n == len(env.accelerations(agent))
    assert table["Agents"] == "`agents = [" + ", ".join(f'"{a}"' for a in env.possible_agents) + "]`"
    assert table["Agents count"] == str(len(env.possible_agents))
    shape = env.observation_space("ego").shape
    assert table["Observation shape"] == str(shape)
    if "### Observation Space" in mod.__doc__:  # the roundabout's page defers to the intersection's
        assert f"`Box({shape[0]},)`" in mod.__doc__
        assert f"`Box({env.state_space.shape[0]},)`" in mod.__doc__


def test_the_table_docstring_states_the_default_table_size():
    import agents.aseq as A
    from agents.aseq_agent import AgentConfig
    cfg = AgentConfig()
    shape = A.state_shape(cfg.discretisation, cfg.tom_order, len(cfg.env.world.ego.actions.accelerations))
    states = int(np.prod(shape[:-1]))
    assert f"= {states:,} states for case C at the defaults" in A.__doc__
    assert " x ".join(str(n) for n in shape[:-1]) in " ".join(A.__doc__.split()).replace(" (yield/slack)", "").replace(
        " (go)", "").replace(" (speed)", "").replace(" (previous acceleration)", "").replace(" (belief)", "")
