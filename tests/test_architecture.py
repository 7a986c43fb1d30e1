"""The layout, read from the source (not from what happens to be imported at run time): imports form no
cycle between files or packages, the layers point one way, no private name crosses a module, and no
module or function outgrows a reader."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("vbi_jax", "tuning", "vbi_app")
LAYERS = {"vbi_jax": 0, "tuning": 1, "vbi_app": 2}
"""Each package may import only packages of a lower layer (and itself)."""
FORBIDDEN = {"vbi_jax": ("tuning", "vbi_app", "matplotlib", "numba"), "tuning": ("vbi_app", "matplotlib", "numba")}
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 80
LONG_ON_PURPOSE = "long on purpose"
"""A function may exceed MAX_FUNCTION_LINES where a comment within its first lines (or just above it) says
why, with these words."""


def modules() -> dict[str, pathlib.Path]:
    """Every module of the three packages by dotted name (a package's ``__init__`` by the package's)."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = modules()


def _package_of(name: str) -> str:
    path = MODULES[name]
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def imports_of(name: str) -> list[tuple[str, str, int]]:
    """``(imported module, imported name or "", line)`` for every import in ``name``'s source, at any depth
    (inside functions too), relative imports resolved."""
    tree = ast.parse(MODULES[name].read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(alias.name, "", node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = _package_of(name).split(".")
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                out.append((sub, "", node.lineno) if sub in MODULES else (base, alias.name, node.lineno))
    return out


def graph() -> dict[str, set[str]]:
    """Our modules and the modules of ours each imports (a parent package's implicit import left out)."""
    edges = {}
    for name in MODULES:
        targets = set()
        for mod, _, _ in imports_of(name):
            while mod and mod not in MODULES:  # ``import a.b.c`` of a name inside a module: the module
                mod = mod.rpartition(".")[0]
            if mod and mod != name:
                targets.add(mod)
        edges[name] = targets
    return edges


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``edges`` as a list of nodes (first repeated last), or None (depth-first search)."""
    state, stack = {}, []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_cycle_finder_finds_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_between_modules():
    cycle = find_cycle(graph())
    assert cycle is None, " -> ".join(cycle)


def test_no_import_cycle_between_packages():
    edges: dict[str, set[str]] = {pkg: set() for pkg in PACKAGES}
    for name, targets in graph().items():
        for t in targets:
            if t.split(".")[0] != name.split(".")[0]:
                edges[name.split(".")[0]].add(t.split(".")[0])
    assert find_cycle(edges) is None, edges
    for pkg, targets in edges.items():
        assert all(LAYERS[t] < LAYERS[pkg] for t in targets), (pkg, targets)


@pytest.mark.parametrize("pkg", sorted(FORBIDDEN))
def test_the_libraries_import_no_application_plotting_or_numba(pkg):
    bad = [f"{name}:{line} imports {mod}" for name in MODULES if name.split(".")[0] == pkg
           for mod, _, line in imports_of(name) if mod.split(".")[0] in FORBIDDEN[pkg]]
    assert bad == []


def _bindings(name: str) -> dict[str, str]:
    """Local names bound to modules of ours by ``name``'s imports (``import vbi_jax as vj``, ``from . import
    controllers as ctl``)."""
    tree = ast.parse(MODULES[name].read_text())
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                out[alias.asname or alias.name.split(".")[0]] = alias.name if alias.asname else alias.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = _package_of(name).split(".")
                base = ".".join(anchor[:len(anchor) - (node.level - 1)] + ([base] if base else []))
            for alias in node.names:
                out[alias.asname or alias.name] = f"{base}.{alias.name}"
    return {k: v for k, v in out.items() if v in MODULES}


def test_no_private_name_is_used_outside_its_module():
    bad = []
    for name in MODULES:
        for mod, member, line in imports_of(name):
            if member.startswith("_") and not member.startswith("__") and mod.split(".")[0] in PACKAGES:
                bad.append(f"{name}:{line} imports {mod}.{member}")
        bound = _bindings(name)
        for node in ast.walk(ast.parse(MODULES[name].read_text())):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and isinstance(node.value, ast.Name) and node.value.id in bound):
                bad.append(f"{name}:{node.lineno} uses {bound[node.value.id]}.{node.attr}")
    assert bad == []


def test_no_module_outgrows_a_reader():
    long = {name: n for name, path in MODULES.items() if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES}
    assert long == {}


def _says_why(lines: list[str], node) -> bool:
    window = lines[max(0, node.lineno - 4):node.lineno + 4]
    return any(LONG_ON_PURPOSE in line for line in window if "#" in line)


def test_no_function_outgrows_a_reader_unless_a_comment_says_why():
    long = []
    for name, path in MODULES.items():
        text = path.read_text()
        lines = text.splitlines()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES and not _says_why(lines, node):
                    long.append(f"{name}.{node.name}: {n} lines")
    assert long == []
