"""The package's import structure: no module uses another's private names, and the smoothing
modules import one way (``ins_fg.smoother`` -> the problems -> the solution, solver and aiding
-> the configuration -> ``factors``), with no import cycle among them.

The imports are read from the source with :mod:`ast` (function-level imports included, since a
lazy import is still a dependency), so nothing is imported to check them.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ins_fg", "factors")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES.get(name, Path()).name == "__init__.py"


def _imports(name: str, path: Path) -> list[tuple[str, list[str], int]]:
    """Every import of a project module in ``path``: ``(target module, imported names, line)``.
    ``from pkg import sub`` counts as an import of ``pkg.sub`` when that is a module."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = name if _is_package(name) else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in PACKAGES:
                    out.append((a.name, [], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] not in PACKAGES:
                continue
            plain = []
            for a in node.names:
                sub = f"{mod}.{a.name}"
                if sub in MODULES:
                    out.append((sub, [], node.lineno))
                else:
                    plain.append(a.name)
            if plain:
                out.append((mod, plain, node.lineno))
    return out


def _private(n: str) -> bool:
    return n.startswith("_") and not (n.startswith("__") and n.endswith("__"))


def _private_uses(name: str, path: Path) -> list[str]:
    """``from other import _x`` and ``other._x`` (``other`` an imported project module)."""
    tree = ast.parse(path.read_text(), str(path))
    bad = [f"{path.relative_to(ROOT)}:{line}: imports {n} from {mod}"
           for mod, names, line in _imports(name, path) if mod != name for n in names if _private(n)]
    aliases = set()
    pkg = name if _is_package(name) else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in PACKAGES:
                    aliases.add(a.asname or a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - (node.level - 1)] + ([node.module] if node.module else []))
            for a in node.names:
                if f"{base}.{a.name}" in MODULES:
                    aliases.add(a.asname or a.name)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases \
                and _private(node.attr):
            bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: uses {node.value.id}.{node.attr}")
    return bad


def test_no_module_uses_another_modules_private_names():
    files = dict(MODULES)
    for f in sorted((ROOT / "benchmarks").glob("*.py")):
        files[f"benchmarks.{f.stem}"] = f
    bad = [b for name, path in files.items() for b in _private_uses(name, path)]
    assert not bad, "\n".join(bad)


def _rank(name: str) -> int | None:
    """The layer of a module: it may import only modules of a lower layer (None: not layered)."""
    if name == "factors" or name.startswith("factors."):
        return 0
    if name in ("ins_fg.smoothing.config", "ins_fg.smoothing.chi_square"):
        return 1
    if name in ("ins_fg.smoothing.solver", "ins_fg.smoothing.aiding", "ins_fg.smoothing.solution"):
        return 2
    if name in ("ins_fg.smoothing.dispatch", "ins_fg.smoothing.dead_reckoning", "ins_fg.smoothing.streaming"):
        return 4  # picks or drives a problem: above them all
    if name == "ins_fg.smoothing.ins_output_stream":
        return 4.5  # drives the INS-output problem over fixed-lag windows (the stream's fingerprint, the pick)
    if name == "ins_fg.smoothing.esg":
        return 3.5  # the ESG problem extends the INS-output one (through its public names)
    if name.startswith("ins_fg.smoothing."):
        return 3  # a problem: raw_imu, ins_output, ...
    if name == "ins_fg.smoother":
        return 5
    return None


def test_the_smoothing_modules_import_one_way():
    layered = [m for m in MODULES if _rank(m) is not None]
    assert {"ins_fg.smoothing.raw_imu", "ins_fg.smoothing.solver", "ins_fg.smoothing.aiding"} <= set(layered)
    bad = []
    for name in layered:
        for target, _, line in _imports(name, MODULES[name]):
            r = _rank(target)
            if target == name or r is None:
                continue
            if r == 0 and _rank(name) == 0:
                continue  # factors use each other (a library of factors, below everything)
            if r >= _rank(name):
                bad.append(f"{name}:{line} imports {target} (layer {r} from layer {_rank(name)})")
    assert not bad, "\n".join(bad)


def test_the_solver_imports_no_problem_and_nothing_imports_the_facade_back():
    solver = {t for t, _, _ in _imports("ins_fg.smoothing.solver", MODULES["ins_fg.smoothing.solver"])}
    assert not {t for t in solver if t.startswith("ins_fg.smoothing") or t == "ins_fg.smoother"}, solver
    back = [n for n in MODULES if n.startswith(("ins_fg.smoothing", "factors"))
            for t, _, _ in _imports(n, MODULES[n]) if t == "ins_fg.smoother"]
    assert not back


@pytest.mark.parametrize("start", ["ins_fg.smoother", "ins_fg.smoothing.raw_imu", "factors.custom"])
def test_no_import_cycle_through_the_smoother(start):
    """Depth-first from ``start`` over project imports: no module is reached again on its own path."""
    graph = {n: sorted({t for t, _, _ in _imports(n, p) if t in MODULES and t != n}) for n, p in MODULES.items()}

    def package_inits(n: str) -> list[str]:
        # importing a.b.c runs a/__init__ and a/b/__init__ first; they are not part of a cycle of c's
        return [".".join(n.split(".")[:i]) for i in range(1, n.count(".") + 1)]

    cycles = []
    state: dict[str, int] = {}

    def visit(n: str, path: list[str]) -> None:
        state[n] = 1
        for t in graph[n]:
            if t in package_inits(n) or n in package_inits(t):
                continue
            if state.get(t) == 1:
                cycles.append(" -> ".join(path[path.index(t):] + [t]))
            elif t not in state:
                visit(t, path + [t])
        state[n] = 2

    visit(start, [start])
    assert not cycles, "\n".join(cycles)


def test_the_facade_keeps_its_public_names():
    import ins_fg
    from ins_fg import smoother

    for n in ("smooth", "SmootherConfig", "SmootherError", "Solution", "INPUT_TOPICS", "prepare", "start_state",
              "forward_filter", "fill_imu_defaults"):
        assert hasattr(smoother, n), n
    assert ins_fg.SmootherConfig is smoother.SmootherConfig
