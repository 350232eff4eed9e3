"""The package's shape: no import circle (function-level imports counted, TYPE_CHECKING-only ones left out),
no module using another module's private names (the Lie core and the kernels' own package aside), the
wings (subpackages by concern: a small root, no wing importing one that imports it back, each saying what
it holds), and the start-up promise of what `import vkfpos_filter` and `vkfpos --help` load."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import vkfpos_filter

PACKAGE = Path(vkfpos_filter.__file__).parent
PRIVATE_OK = {"vkfpos_filter.lie._so3", "vkfpos_filter.lie._se3"}


def _modules():
    """Module name -> parsed tree, for every module of the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = (ast.parse(path.read_text()), path.name == "__init__.py")
    return out


def _type_checking_only(tree):
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for sub in node.body for n in ast.walk(sub))
    return skip


def _imports(modules):
    """Module -> [(imported package module, name taken from it or None)], from every import statement."""
    out = {}
    for name, (tree, is_package) in modules.items():
        skip, found = _type_checking_only(tree), []
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                found += [(a.name, None) for a in node.names if a.name in modules]
            elif isinstance(node, ast.ImportFrom):
                base = name.split(".") if is_package else name.split(".")[:-1]
                if node.level:
                    base = base[: len(base) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                for alias in node.names:
                    if f"{target}.{alias.name}" in modules:
                        found.append((f"{target}.{alias.name}", None))
                    elif target in modules:
                        found.append((target, alias.name))
        out[name] = found
    return out


def test_the_package_has_no_import_circle():
    modules = _modules()
    graph = {m: {t for t, _ in found if t != m} for m, found in _imports(modules).items()}
    state, path = {}, []

    def visit(m):  # depth-first: a module met again while still on the path closes a circle
        state[m] = "open"
        path.append(m)
        for t in sorted(graph[m]):
            assert state.get(t) != "open", "import circle: " + " -> ".join(path[path.index(t) :] + [t])
            if t not in state:
                visit(t)
        path.pop()
        state[m] = "done"

    assert len(graph) > 50
    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_no_module_takes_another_modules_private_names():
    modules = _modules()
    taken = []
    for m, found in _imports(modules).items():
        for target, name in found:
            kernels = m.startswith("vkfpos_filter._kernels") and target.startswith("vkfpos_filter._kernels")
            if name and name.startswith("_") and not name.startswith("__") and target not in PRIVATE_OK | {m}:
                if not kernels:
                    taken.append(f"{m} <- {target}.{name}")
    assert not taken, taken


def _loaded(code):
    result = subprocess.run([sys.executable, "-c", f"{code}\nimport sys; print(sorted(sys.modules))"],
                            capture_output=True, text=True, check=True)  # fmt: skip
    return set(eval(result.stdout.strip().splitlines()[-1]))


def test_start_up_loads_only_what_it_needs():
    heavy = {"numba", "scipy", "onnxruntime", "onnx", "matplotlib", "cv2", "filterpy", "tqdm", "torch"}
    assert not (heavy | {"vkfpos_filter.fusion.sequences"}) & _loaded("import vkfpos_filter")
    helped = _loaded("from vkfpos_filter.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass")
    assert "vkfpos_filter.cli.run" in helped  # every verb's parser was built
    assert not (heavy | {"vkfpos_filter.fusion.sequences", "vkfpos_filter.fusion.adaptive"}) & helped
    figures = _loaded("import vkfpos_filter.evaluation.plots, vkfpos_filter.evaluation.labels")
    assert not {"vkfpos_filter.fusion.sequences", "vkfpos_filter.filtering.ekf"} & figures  # no filter stack


def _wing(module):
    """The wing a module belongs to: its subpackage, "root" for the root's helpers, None for the package's
    own __init__ and __main__ (which may import any wing)."""
    parts = module.split(".")
    if module in ("vkfpos_filter", "vkfpos_filter.__main__"):
        return None
    return parts[1] if (PACKAGE / parts[1] / "__init__.py").exists() else "root"


def _wing_graph():
    graph = {}
    for m, found in _imports(_modules()).items():
        for target, _ in found:
            a, b = _wing(m), _wing(target)
            if a is not None and b is not None and a != b:
                graph.setdefault(a, set()).add(b)
    return graph


def test_the_root_is_small_and_the_wings_many():
    root = [p.name for p in PACKAGE.glob("*.py") if p.name not in ("__init__.py", "__main__.py")]
    wings = [p.parent.name for p in PACKAGE.glob("*/__init__.py")]
    assert len(root) <= 12, root
    assert len(wings) >= 7, wings


def test_no_wing_imports_one_that_imports_it_back_and_the_root_imports_none():
    graph = _wing_graph()
    assert not graph.get("root"), f"the root's helpers import wings: {graph.get('root')}"
    depth = {}

    def level(wing, path):  # the longest chain of wing imports from here; a wing met again is a circle
        assert wing not in path, "wing circle: " + " -> ".join(path[path.index(wing) :] + [wing])
        if wing not in depth:
            depth[wing] = 1 + max((level(t, path + [wing]) for t in graph.get(wing, ())), default=0)
        return depth[wing]

    assert max(level(w, []) for w in graph) <= 10


def test_each_wing_says_what_it_holds_and_what_it_may_import():
    for init in PACKAGE.glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and len(doc.splitlines()) >= 3, f"{init}: a docstring of what the wing holds"
        assert "May import" in doc, f"{init}: say what the wing may import"


def test_no_test_patches_a_private_name():
    patched = []
    for path in Path(__file__).parent.rglob("*.py"):
        text = path.read_text()
        patched += [f"{path.name}: {n}" for n in re.findall(r"setattr\([^,\n]+,\s*[\"'](_[a-zA-Z]\w*)", text)]
        patched += [f"{path.name}: {n}" for n in re.findall(r"setattr\([\"']vkfpos_filter[\w.]*\.(_[a-zA-Z]\w*)", text)]
    assert not patched, patched
