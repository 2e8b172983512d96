"""The package's import graph: no cycle, and each layer imports only the layers below it (DESIGN.md Sec. 2)."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "rararl_jax"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in PKG.rglob("*.py")}


def _is_main_guard(node: ast.AST) -> bool:
    """``if __name__ == "__main__":`` (its body runs as the ``__main__`` module, never on import)."""
    return (isinstance(node, ast.If) and isinstance(node.test, ast.Compare)
            and isinstance(node.test.left, ast.Name) and node.test.left.id == "__name__")


def _imported(name: str, alias: str | None = None) -> str | None:
    """The package module an import refers to (``from X import alias`` may name a submodule)."""
    if alias is not None and f"{name}.{alias}" in MODULES:
        return f"{name}.{alias}"
    return name if name in MODULES else None


def _imports(module: str) -> set[str]:
    """Package modules ``module`` imports anywhere (also inside functions), except in a __main__ guard."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if _is_main_guard(node):
            return
        if isinstance(node, ast.Import):
            found.update(m for a in node.names if (m := _imported(a.name)))
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.update(m for a in node.names if (m := _imported(node.module, a.name)))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(MODULES[module].read_text()))
    found.discard(module)
    return found


GRAPH = {m: _imports(m) for m in MODULES}


def _closure(module: str) -> set[str]:
    seen, todo = set(), [module]
    while todo:
        for dep in GRAPH[todo.pop()]:
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


def test_the_import_graph_has_no_cycle():
    cycles = sorted(m for m in GRAPH if m in _closure(m))
    assert not cycles, f"modules on an import cycle: {cycles}"


def test_evaluation_does_not_reach_the_trainer_or_the_cli():
    reached = _closure("rararl_jax.evaluate")
    assert not reached & {"rararl_jax.train", "rararl_jax.runner", "rararl_jax.cli", "rararl_jax.sweep"}, reached


def test_lower_layers_import_nothing_above_them():
    for module, deps in GRAPH.items():
        if module.startswith("rararl_jax.env"):  # the simulator: only itself and private helpers
            assert all(d.startswith(("rararl_jax.env", "rararl_jax._")) for d in deps), (module, deps)
        if module.startswith("rararl_jax.agent"):  # agent building blocks: not the env, not the trainer
            assert all(d.startswith(("rararl_jax.agent", "rararl_jax._")) for d in deps), (module, deps)
    for low in ("rararl_jax.config", "rararl_jax.schedule", "rararl_jax.rollout", "rararl_jax.build",
                "rararl_jax.rundir"):
        assert not _closure(low) & {"rararl_jax.train", "rararl_jax.runner", "rararl_jax.evaluate",
                                    "rararl_jax.cli", "rararl_jax.reproduce"}, low


ENTRY_POINTS = ("train", "evaluate", "reproduce", "results", "risk")


def test_each_entry_point_owns_its_main_on_its_own_top_floor():
    """``python -m rararl_jax.X`` runs X.py's thin shim, which calls ``rararl_jax.X_cli.main``; only the
    X_cli modules and the low-floor cliutil parse arguments, and nothing but the shims (and the
    compatibility names of rararl_jax.cli) imports an X_cli module; cliutil stays on the low floor."""
    clis = {f"rararl_jax.{name}_cli" for name in ENTRY_POINTS}
    for name in ENTRY_POINTS:
        tree = ast.parse(MODULES[f"rararl_jax.{name}"].read_text())
        assert "main" not in {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}, name
        guards = [n for n in tree.body if _is_main_guard(n)]
        assert len(guards) == 1 and len(guards[0].body) == 3, f"{name}: a thin __main__ shim"
        shim = {a.module for a in guards[0].body if isinstance(a, ast.ImportFrom)}
        assert shim == {"rararl_jax.cliutil", f"rararl_jax.{name}_cli"}, (name, shim)
    parsers = {m for m, p in MODULES.items() if "import argparse" in p.read_text()}
    assert clis <= parsers and not parsers & {f"rararl_jax.{name}" for name in ENTRY_POINTS}, parsers
    for module, deps in GRAPH.items():
        if module not in {"rararl_jax.cli", "rararl_jax.__main__"}:
            assert not deps & (clis | {"rararl_jax.cli"}), (module, deps & clis)
    floor = {"rararl_jax.rundir", "rararl_jax.signals", "rararl_jax.sweep"}
    floor |= set().union(*(_closure(m) for m in floor))
    assert _closure("rararl_jax.cliutil") <= floor, _closure("rararl_jax.cliutil") - floor
