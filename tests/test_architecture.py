"""The layers of both packages, as docs/architecture.md states them: each module imports only
from its own layer or those below, and no two modules import each other in a circle (imports
inside functions count, relative ones too; TYPE_CHECKING-only imports do not).

planners: errors, backend, kernel_cache -> geom -> kin -> optim, motion -> komo; never manip_env.
manip_env: errors, cli, episodes, observation, robot, scene, sensors, parallel -> control, tasks (and the package,
which registers the tasks' ids) -> env, vector -> policies -> learning -> rollout (the command that
runs any policy, learned ones included)."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOT = REPO / "planners"
LAYER = {"errors": 0, "backend": 0, "kernel_cache": 0, "geom": 1, "kin": 2, "optim": 3, "motion": 3, "komo": 4}
MANIP_LAYER = {"errors": 0, "cli": 0, "episodes": 0, "observation": 0, "robot": 0, "scene": 0, "sensors": 0, "parallel": 0,
               "randomization": 0,
               "control": 1, "tasks": 1, "env": 2, "vector": 2, "policies": 3, "learning": 4, "rollout": 5}


def _module_graph(package: str) -> dict[str, set[str]]:
    """Each module of ``package`` (dotted name) -> every module name it imports (absolute, relative
    imports resolved; ``from a import b`` names ``a.b`` where that is a module, else ``a``)."""
    root = REPO / package
    modules = {".".join(((package,) + p.relative_to(root).with_suffix("").parts)).removesuffix(".__init__")
               for p in root.rglob("*.py")}
    graph = {}
    for path in root.rglob("*.py"):
        parts = (package,) + path.relative_to(root).with_suffix("").parts
        is_init = parts[-1] == "__init__"
        mod = ".".join(parts[:-1] if is_init else parts)
        here = mod.split(".") if is_init else mod.split(".")[:-1]  # the package relative imports start from
        tree = ast.parse(path.read_text())
        skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                and ast.unparse(node.test) == "TYPE_CHECKING" for n in ast.walk(node)}
        deps = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = here[:len(here) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                subs = {f"{base}.{a.name}" for a in node.names}
                deps |= subs & modules
                if subs - modules:  # names defined in the module (or package) itself
                    deps.add(base)
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names}
        graph[mod] = deps
    return graph


def _imports() -> dict[str, set[str]]:
    graph = _module_graph("planners")
    return {m: {d for d in deps if d in graph and d != m} | {d for d in deps if d.startswith("manip_env")}
            for m, deps in graph.items()}


def _manip_imports() -> dict[str, set[str]]:
    graph = _module_graph("manip_env")
    return {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}


def _manip_layer(mod: str) -> int:
    return 1 if mod == "manip_env" else MANIP_LAYER[mod.split(".")[1]]


def test_manip_env_imports_follow_the_layers():
    graph = _manip_imports()
    assert len(graph) > 30 and all(m == "manip_env" or m.split(".")[1] in MANIP_LAYER for m in graph), \
        f"modules outside the stated layers: {sorted(m for m in graph if m != 'manip_env' and m.split('.')[1] not in MANIP_LAYER)}"
    bad = [(m, d) for m, deps in graph.items() for d in deps if _manip_layer(d) > _manip_layer(m)]
    assert not bad, f"imports against the layers: {bad}"


def test_manip_env_has_no_import_cycles():
    graph = _manip_imports()
    for m in graph:  # packages' __init__ files re-export their modules: their own imports are edges
        graph[m] = {d for d in graph[m] if not m.startswith(d + ".")}  # a module importing its own package
    _assert_acyclic(graph)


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
    _assert_acyclic(graph)


def _assert_acyclic(graph: dict[str, set[str]]) -> None:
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


def _kernels() -> dict[str, tuple[ast.FunctionDef, set[str]]]:
    """Every njit function of the kernel files by name -> (its definition, its decorator's options)."""
    from planners.kernel_cache import KERNEL_FILES

    out = {}
    for rel in KERNEL_FILES:
        for node in ast.parse((ROOT / rel).read_text()).body:
            if isinstance(node, ast.FunctionDef):
                for d in node.decorator_list:
                    if isinstance(d, ast.Call) and ast.unparse(d.func) == "njit":
                        out[node.name] = (node, {ast.unparse(k) for k in d.keywords})
    return out


def test_kernels_without_reference_counts_call_and_return_no_arrays():
    """A kernel compiled without reference counts (``_nrt=False``, docs/architecture.md) compiles
    what it calls without them too: a callee that returned a view or a new array would hand its
    caller a reference never counted. So such a kernel calls only kernels compiled without them or
    inlined helpers, and returns no array: no array parameter and no slice."""
    kernels = _kernels()
    bare = {name for name, (_, opts) in kernels.items() if "_nrt=False" in opts}
    inlined = {name for name, (_, opts) in kernels.items() if "inline='always'" in opts}
    assert len(bare) >= 20, sorted(bare)  # the evaluation's kernels are among them
    problems = []
    for name in sorted(bare):
        node = kernels[name][0]
        arrays = {v.value.id for v in ast.walk(node)  # the parameters it indexes or takes a shape of
                  if isinstance(v, (ast.Subscript, ast.Attribute)) and isinstance(v.value, ast.Name)
                  and (isinstance(v, ast.Subscript) or v.attr == "shape")} & {a.arg for a in node.args.args}
        for sub in ast.walk(node):
            if isinstance(sub, ast.Call) and isinstance(sub.func, ast.Name) and sub.func.id in kernels \
                    and sub.func.id not in bare | inlined:
                problems.append(f"{name} calls {sub.func.id}, compiled with reference counts")
            if isinstance(sub, ast.Return) and sub.value is not None:
                values = sub.value.elts if isinstance(sub.value, ast.Tuple) else [sub.value]
                for v in values:
                    if (isinstance(v, ast.Name) and v.id in arrays) or \
                            (isinstance(v, ast.Subscript) and isinstance(v.slice, (ast.Slice, ast.Tuple))):
                        problems.append(f"{name} returns {ast.unparse(v)}")
    assert not problems, problems
