"""The house rules of the source tree, read from the code with ``ast`` (no Blender, no imports
of the project): no import circles, no private names across modules, the engine free of
Blender, the UI free of operators, sub-packages entered through their public API only, and
modules of a readable size. See docs/ARCHITECTURE.md for the rules and why."""

from __future__ import annotations

import ast
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Folders shipped in the extension, plus its top-level ``__init__.py`` (module name "").
SHIPPED = ("elastic_anim", "operators", "ui")
#: Engine sub-packages entered only through ``__init__.__all__`` from outside.
API_PACKAGES = ("elastic_anim.dynamics", "elastic_anim.bem", "elastic_anim.refit")
BLENDER_MODULES = {"bpy", "bmesh", "mathutils", "gpu", "bl_ui", "bpy_extras", "addon_utils"}
MAX_MODULE_LINES = 450


def _module_files() -> dict:
    """{dotted module name: path} of every shipped module ("" is the extension itself)."""
    files = {"": os.path.join(ROOT, "__init__.py")}
    for top in SHIPPED:
        for folder, _, names in os.walk(os.path.join(ROOT, top)):
            for name in names:
                if not name.endswith(".py"):
                    continue
                path = os.path.join(folder, name)
                parts = os.path.relpath(path, ROOT)[:-3].split(os.sep)
                if parts[-1] == "__init__":
                    parts = parts[:-1]
                files[".".join(parts)] = path
    return files


FILES = _module_files()
TREES = {name: ast.parse(open(path, encoding="utf-8").read(), path) for name, path in FILES.items()}


def _is_package(module: str) -> bool:
    return FILES[module].endswith("__init__.py")


def _join(*parts: str) -> str:
    return ".".join(p for p in parts if p)


def _resolve(module: str, node: ast.ImportFrom) -> str | None:
    """Absolute project name of ``from <node> import ...`` inside ``module`` (None: outside)."""
    if node.level == 0:
        base = node.module or ""
        return base if base.split(".")[0] in SHIPPED and base in FILES else None
    package = module if _is_package(module) else module.rpartition(".")[0]
    for _ in range(node.level - 1):
        package = package.rpartition(".")[0]
    return _join(package, node.module or "")


def imports(module: str):
    """(target module, imported name or None, node) for every project import in ``module``,
    at any depth (imports inside functions count). ``from pkg import sub`` where ``sub`` is a
    module of the project targets ``pkg.sub``."""
    for node in ast.walk(TREES[module]):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(module, node)
            if target is None:
                continue
            for alias in node.names:
                sub = _join(target, alias.name)
                if sub in FILES:
                    yield sub, None, node
                else:
                    yield target, alias.name, node
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in FILES and alias.name.split(".")[0] in SHIPPED:
                    yield alias.name, None, node


def _graph() -> dict:
    return {m: sorted({t for t, _, _ in imports(m) if t != m and t in FILES}) for m in FILES}


def _cycles(graph: dict) -> list:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(graph[root]))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root), on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter[0]
                    counter[0] += 1
                    stack.append(child), on_stack.add(child)
                    work.append((child, iter(graph[child])))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    out.append(sorted(component))
    return out


def _public_names(package: str) -> set:
    for node in TREES[package].body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in node.targets):
            return set(ast.literal_eval(node.value))
    return set()


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def test_the_tree_was_read():
    # The checks below mean nothing if the walk found no code.
    assert {"elastic_anim", "elastic_anim.dynamics.force", "operators", "ui"} <= set(FILES)
    assert sum(1 for m in FILES for _ in imports(m)) > 100


def test_no_import_circles():
    assert _cycles(_graph()) == []


def test_the_circle_check_finds_a_circle():
    assert _cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == [["a", "b", "c"]]


def test_no_private_name_imported_across_modules():
    bad = [f"{m}: {name} from {t}" for m in FILES for t, name, _ in imports(m)
           if name and name.startswith("_") and not name.startswith("__") and t != m]
    assert bad == []


def test_no_private_attribute_of_an_imported_module():
    bad = []
    for m in FILES:
        bound = {}
        for target, name, node in imports(m):
            for alias in node.names:
                if name is None and _join(target.rpartition(".")[2]) == alias.name.rpartition(".")[2]:
                    bound[alias.asname or alias.name] = target
        for node in ast.walk(TREES[m]):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in bound and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                bad.append(f"{m}: {node.value.id}.{node.attr}")
    assert bad == []


def test_the_engine_never_imports_blender():
    bad = []
    for m, tree in TREES.items():
        if not _inside(m, "elastic_anim"):
            continue
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            bad += [f"{m}: {n}" for n in names if n.split(".")[0] in BLENDER_MODULES]
    assert bad == []


def test_the_engine_never_imports_the_blender_side():
    bad = [f"{m} -> {t}" for m in FILES if _inside(m, "elastic_anim")
           for t, _, _ in imports(m) if not _inside(t, "elastic_anim")]
    assert bad == []


def test_ui_never_imports_operators():
    bad = [f"{m} -> {t}" for m in FILES if _inside(m, "ui")
           for t, _, _ in imports(m) if _inside(t, "operators")]
    assert bad == []


def test_sub_packages_are_entered_through_their_public_api():
    bad = []
    for package in API_PACKAGES:
        public = _public_names(package)
        assert public, f"{package} has no __all__"
        for m in FILES:
            if _inside(m, package):
                continue
            for target, name, _ in imports(m):
                if _inside(target, package) and target != package:
                    bad.append(f"{m} imports the internal module {target}")
                elif target == package and name and name not in public:
                    bad.append(f"{m} imports {name}, not in {package}.__all__")
    assert bad == []


@pytest.mark.parametrize("module", sorted(FILES))
def test_module_size(module):
    with open(FILES[module], encoding="utf-8") as f:
        assert sum(1 for _ in f) <= MAX_MODULE_LINES
