"""The layering docs/architecture.md states, checked on the source: kernels/ (the numerics)
never imports sweep/, and the engine's modules import each other without a circle (lazy
imports inside functions count: a circle there is still one)."""
import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path, package: str) -> set:
    """Every module ``path`` imports (absolute names), at the top or inside functions."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
                out.add(mod)
                if not node.module:
                    out.update(f"{mod}.{a.name}" for a in node.names)
            else:
                out.add(node.module)
    return out


def _graph(folder: str) -> dict:
    pkg = folder.replace("/", ".")
    mods = {f"{pkg}.{p.stem}": p for p in (ROOT / folder).glob("*.py") if p.stem != "__init__"}
    return {m: {i for i in _imports(p, pkg) if i in mods and i != m} for m, p in mods.items()}


def _cycle(graph: dict):
    state = {}

    def visit(m, stack):
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                c = visit(n, stack + [n])
                if c:
                    return c
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            c = visit(m, [m])
            if c:
                return c
    return None


def test_kernels_never_import_sweep():
    bad = [f"{p.relative_to(ROOT)} imports {i}" for p in (ROOT / "kernels").rglob("*.py")
           for i in _imports(p, "kernels") if i == "sweep" or i.startswith("sweep.")]
    assert not bad, bad


def test_engine_has_no_import_circle():
    cyc = _cycle(_graph("sweep/engine"))
    assert cyc is None, " -> ".join(cyc)


def test_the_cycle_finder_finds_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_every_engine_cache_is_bounded_and_registered():
    """The per-process caches live in sweep.engine.caches: bounded LRU maps (oldest out first,
    the byte bound checked at every use) that clear_all empties."""
    import sweep.engine.choices  # noqa: F401  (registers the mesh check's function cache)
    from sweep.engine import caches

    c = caches.BoundedCache("test cache", 2, max_bytes=10, size_of=lambda v: v)
    try:
        for k, v in (("a", 1), ("b", 2), ("c", 3)):
            c.get(k, lambda v=v: v)
        assert "a" not in c and len(c) == 2            # entries bound, least recently used out
        c.get("b", lambda: 99)                          # b used again: kept, not remade
        c.get("d", lambda: 8)                           # 2 + 8 = 10 bytes: fits with b
        assert "c" not in c and "b" in c
        c.get("e", lambda: 9)                           # 9 + 8 > 10: only e is kept
        assert len(c) == 1 and "e" in c
        caches.clear_all()
        assert len(c) == 0
        names = {n for n, _, bound in caches.describe()}
        assert {"scenes", "problems", "observations", "scene sources", "mesh check errors"} <= names
        assert all(bound for _, _, bound in caches.describe())
    finally:
        caches.CACHES.pop("test cache")
    for path in (ROOT / "sweep" / "engine").glob("*.py"):   # no cache of its own elsewhere
        if path.name != "caches.py":
            assert "OrderedDict()" not in path.read_text(), path.name


#: the longest argument list a function of sweep/ may take (named structures beyond that:
#: storage.Layout, evaluate.Batch, runner.RunOptions); kernels/ keep Numba's plain arguments
MAX_SWEEP_ARGS = 9


def code_shape(root: Path = ROOT) -> list:
    """[(lines, arguments, 'path:line name')] of every function of sweep/, kernels/ and
    run_sweep.py (self/cls not counted)."""
    rows = []
    files = sorted((root / "sweep").rglob("*.py")) + sorted((root / "kernels").rglob("*.py")) + [root / "run_sweep.py"]
    for p in files:
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = n.args
                k = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
                k -= bool(a.args and a.args[0].arg in ("self", "cls"))
                rows.append((n.end_lineno - n.lineno + 1, k, f"{p.relative_to(root)}:{n.lineno} {n.name}"))
    return rows


def test_no_long_argument_lists_in_sweep():
    long = [r for r in code_shape() if r[2].startswith("sweep") and r[1] > MAX_SWEEP_ARGS]
    assert not long, long


def test_kernels_take_named_structures_not_long_positional_lists():
    """kernels/: at most MAX_SWEEP_ARGS positional arguments (the jitted kernels take
    integrators.Phase, Coefficients, Segment, Workspace, StepGuard, kkt.LUFactors; a public
    function's run options, as simulate's, are keyword-only: named at every call), and no
    tuple of arrays indexed by position."""
    long = []
    for p in sorted((ROOT / "kernels").glob("*.py")):
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, ast.FunctionDef):
                k = len(n.args.posonlyargs) + len(n.args.args) + bool(n.args.vararg)
                if k > MAX_SWEEP_ARGS:
                    long.append(f"{p.name}:{n.lineno} {n.name} ({k})")
    assert not long, long
    src = (ROOT / "kernels" / "integrators.py").read_text()
    assert not re.search(r"\b(ops|work|coef|seg|lu)\[\d+\]", src)


if __name__ == "__main__":       # the figures docs/architecture.md quotes
    rows = code_shape()
    print("longest functions:", *[f"  {r[0]} lines  {r[2]}" for r in sorted(rows, reverse=True)[:5]], sep="\n")
    print("longest argument lists:", *[f"  {r[1]} args  {r[2]}" for r in sorted(rows, key=lambda r: -r[1])[:5]],
          sep="\n")
