"""The layering of docs/architecture.md: every import of every module points down the stack."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("aseq_marl", "agents", "envs")


def stack() -> dict[str, int]:
    """``{package: layer}`` from the table in docs/architecture.md (its first text block)."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    block = text.split("```text", 1)[1].split("```", 1)[0]
    layers = {}
    for line in block.splitlines():
        m = re.match(r"^(\d+)\s+\w+\s+([\w.]+)\s", line)
        if m:
            layers[m.group(2)] = int(m.group(1))
    return layers


def layer_of(module: str, layers: dict[str, int]) -> int | None:
    best = None
    for pkg, lv in layers.items():
        if (module == pkg or module.startswith(pkg + ".")) and (best is None or len(pkg) > len(best[0])):
            best = (pkg, lv)
    return best[1] if best else None


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def is_module(name: str) -> bool:
    p = ROOT.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def project_imports(path: Path, source: str | None = None) -> list[tuple[int, str]]:
    """(line, imported project module) for every import in the file, lazy ones included."""
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text() if source is None else source, str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append((node.lineno, sub if is_module(sub) else base))
    return [(ln, m) for ln, m in out if m.split(".")[0] in PACKAGES]


def modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def test_the_stack_is_written_down_once_and_complete():
    layers = stack()
    assert layers == {"aseq_marl": 5, "agents": 4, "aseq_marl.method": 3, "envs": 2, "aseq_marl.model": 1}
    for path in modules():
        assert layer_of(module_name(path), layers) is not None, path


def test_every_import_points_down():
    layers = stack()
    upward = []
    for path in modules():
        me = module_name(path)
        mine = 1 if me == "aseq_marl" else layer_of(me, layers)  # the package init runs under the model
        for line, target in project_imports(path):
            theirs = 1 if target == "aseq_marl" else layer_of(target, layers)  # the version only
            if me == "aseq_marl" or theirs > mine:
                upward.append(f"{path.relative_to(ROOT)}:{line} ({me}, layer {mine}) imports {target} (layer {theirs})")
    assert not upward, "imports pointing up the stack of docs/architecture.md:\n" + "\n".join(upward)


def test_the_checker_sees_an_upward_import():
    """The test above can fail: a world importing a policy is caught, lazily, relatively or not."""
    src = "import numpy\nfrom . import kinematics\ndef f():\n    from agents.scripted import Lawful\n    return Lawful\n"
    probe = ROOT / "envs" / "probe.py"  # never written: the source is given
    found = [m for _, m in project_imports(probe, src)]
    assert found == ["envs.kinematics", "agents.scripted"]
    layers = stack()
    assert layer_of("agents.scripted", layers) > layer_of(module_name(probe), layers)
