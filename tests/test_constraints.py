"""The constraints file pins every dependency the README's commands install (issue 12)."""

from __future__ import annotations

import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]


def pins() -> dict[str, Version]:
    out = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        assert sep, f"constraints.txt: {line!r} is not pinned with =="
        out[canonicalize_name(name)] = Version(version)
    return out


def test_every_dependency_is_pinned_within_its_range():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    # what `pip install -c constraints.txt -e ".[test]"` installs; other extras (ray, bench) are pinned when present
    deps = list(project["dependencies"]) + list(project.get("optional-dependencies", {}).get("test", []))
    p = pins()
    assert "aseq-marl" not in p  # the project itself is installed editable, not pinned
    for text in deps:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        assert name in p, f"{req.name} is not pinned in constraints.txt"
        assert req.specifier.contains(p[name], prereleases=True), f"{req.name}=={p[name]} violates {text!r}"
