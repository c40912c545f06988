"""The layering README states, read from the source with `ast` (every import, also those inside
functions): data flows models <- envs <- datagen <- policy / teleop <- eval, policy and teleop do not
import each other, the root's utilities (durable, lifetime, settings) import no other lcdp module, and no
two modules import each other, directly or round a longer loop."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYER = {"models": 0, "durable": 0, "lifetime": 0, "settings": 0, "envs": 1, "datagen": 2, "policy": 3, "teleop": 3,
         "eval": 4, "cli": 5, "__init__": 5}
NOT_PACKAGE = ("tests", "examples", "build", "dist", "setup.py")


def _modules() -> dict[str, Path]:
    found = {}
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        if rel.parts[0] in NOT_PACKAGE or any(p.startswith(".") or p.endswith(".egg-info") for p in rel.parts):
            continue
        parts = list(rel.with_suffix("").parts)
        if parts[-1] == "__init__" and len(parts) > 1:
            parts = parts[:-1]
        found[".".join(["lcdp", *parts])] = path
    return found


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The lcdp modules `name` imports (a `from X import y` names X.y when that is a module)."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name and target != "lcdp":
                out.add(target)
    return out


def _layer(module: str) -> tuple[str, int]:
    top = module.split(".")[1] if "." in module else "__init__"
    return top, LAYER[top]


def _graph():
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def test_every_import_points_down_the_layers():
    upward = []
    for name, targets in _graph().items():
        (room, level) = _layer(name)
        for target in targets:
            (other, other_level) = _layer(target)
            if other_level > level or (other_level == level and other != room):
                upward.append(f"{name} -> {target}")
    assert not upward, "imports against the layering:\n" + "\n".join(sorted(upward))


def test_no_import_cycles():
    graph = _graph()
    cycles, state = [], {}

    def visit(node, stack):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_reader_sees_imports_inside_functions():
    """The checker itself: a lazy import in a function body counts."""
    modules = _modules()
    assert "lcdp.policy.data" in _imports("lcdp.policy.train", modules["lcdp.policy.train"], modules)
    assert len(modules) > 50
