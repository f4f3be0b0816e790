"""The planners package's layers: each module imports only from its own layer or those below
(geom -> kin -> optim, motion -> komo), never from manip_env, and no two modules import each
other in a circle (imports inside functions count; TYPE_CHECKING-only imports do not)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "planners"
LAYER = {"errors": 0, "backend": 0, "kernel_cache": 0, "geom": 1, "kin": 2, "optim": 3, "motion": 3, "komo": 4}


def _imports() -> dict[str, set[str]]:
    graph = {}
    for path in ROOT.rglob("*.py"):
        mod = ".".join(("planners",) + path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        tree = ast.parse(path.read_text())
        skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                and ast.unparse(node.test) == "TYPE_CHECKING" for n in ast.walk(node)}
        deps = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps.add(node.module)
                deps |= {f"{node.module}.{a.name}" for a in node.names}
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names}
        graph[mod] = deps
    return {m: {d for d in deps if d in graph and d != m} | {d for d in deps if d.startswith("manip_env")}
            for m, deps in graph.items()}


def _layer(mod: str) -> int:
    return LAYER.get(mod.split(".")[1], 0) if mod != "planners" else 99


def test_planners_imports_follow_the_layers():
    graph = _imports()
    assert len(graph) > 20
    bad = [(m, d) for m, deps in graph.items() for d in deps
           if d.startswith("manip_env") or (m != "planners" and not m.endswith("__init__")
                                             and d != "planners" and _layer(d) > _layer(m))]
    assert not bad, f"imports against the layers: {bad}"


def test_planners_has_no_import_cycles():
    graph = _imports()
    for m in graph:
        graph[m].discard("planners")  # the package's __init__ re-exports; modules import its submodules
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                raise AssertionError(f"import cycle: {' -> '.join(path[path.index(d):] + [d])}")
            if d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


def test_kernel_cache_is_dropped_when_any_kernel_file_changes(tmp_path):
    """numba invalidates a cached kernel only when its own file changes; kernel_cache drops all of
    them together when any kernel file's content changes (a callee in another file included)."""
    import warnings

    from planners import kernel_cache

    files = ("a/kernels.py", "b/kernels.py")
    for rel in files:
        (tmp_path / rel).parent.mkdir()
        (tmp_path / rel).write_text("x = 1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert kernel_cache.check(tmp_path, files)  # nothing stamped yet
        dirs = kernel_cache._dirs(tmp_path, files)
        cached = [d / "kernels.f-1.py311.nbi" for d in dirs]
        for f in cached:
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_text("")
        assert not kernel_cache.check(tmp_path, files) and all(f.exists() for f in cached)
        (tmp_path / "b/kernels.py").write_text("x = 2\n")  # only b changes: a's cache goes too
        assert kernel_cache.check(tmp_path, files)
    assert not any(f.exists() for f in cached)
