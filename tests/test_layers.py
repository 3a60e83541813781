"""The extension's imports go one way: kernels (bpy-free) <- data in and out <- features <- the bake
job <- command line, operators, panels <- registration. Read from the source with `ast` (no bpy):
every import, at module level or inside a function, relative imports resolved."""

import ast
import io
import os
import tokenize


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PARTS = ("addon", "kernels", "operators", "panels")  # with the root __init__: what the zip holds

# Each module's layer; a module may import modules of its own layer or below, never above.
# A new module goes into this table (the test fails on a module it does not know).
LAYERS = {
    "kernels": 0,  # every kernels/ module: physics and geometry, no bpy
    "addon.exr": 1,  # EXR files on disk
    "addon.properties": 1,  # declarations only
    "addon.snapshot": 2,  # Blender data in
    "addon.surface": 2,
    "addon.writeback": 2,  # lightmaps out
    "addon.preview": 3,  # features
    "addon.gltf": 3,  # the glTF exporter's hook
    "addon.sky_prt": 3,
    "addon.sky_settings": 3,
    "addon.sky_sun": 3,
    "addon.sky_world": 3,
    "addon.sky_relight": 4,  # moves prt, sun and world together
    "addon.bake": 5,  # the bake job, and Clear
    "addon.farm": 5,  # the bake job split into farm tasks
    "addon.cli": 6,  # what a user drives
    "addon.sky_options": 6,
    "operators": 6,
    "panels": 6,
    "addon": 7,  # registration
    "": 8,  # the extension's __init__
}
BLENDER_MODULES = {"bpy", "bpy_extras", "mathutils", "bmesh", "gpu", "gpu_extras", "blf", "bl_math", "idprop",
                   "aud", "freestyle", "imbuf", "bl_ui", "bl_operators"}


def _sources():
    """module name ('' for the root __init__, 'addon.bake', ...) -> (path, is_package)."""
    out = {"": (os.path.join(ROOT, "__init__.py"), True)}
    for part in PARTS:
        for folder, dirs, files in os.walk(os.path.join(ROOT, part)):
            dirs[:] = [d for d in dirs if d != "__pycache__"]
            for name in files:
                if name.endswith(".py"):
                    path = os.path.join(folder, name)
                    dotted = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                    package = name == "__init__.py"
                    out[dotted[:-len(".__init__")] if package else dotted] = (path, package)
    return out


SOURCES = _sources()


def layer(module: str) -> int:
    """The layer of a module: its own entry, else its part's ('kernels', 'operators', 'panels')."""
    if module in LAYERS:
        return LAYERS[module]
    part = module.split(".")[0]
    if part in ("kernels", "operators", "panels"):
        return LAYERS[part]
    raise AssertionError(f"{module or '__init__'}: not in test_layers.LAYERS; give it a layer")


def _join(*names):
    return ".".join(n for n in names if n)


def _resolve(module: str, package: bool, node) -> tuple[list[str], list[str]]:
    """(extension modules, outside top-level modules) that one import statement names."""
    if isinstance(node, ast.Import):
        return [], [a.name.split(".")[0] for a in node.names]
    if node.level == 0:
        return [], [node.module.split(".")[0]]
    base = module if package else module.rpartition(".")[0]
    for _ in range(node.level - 1):
        base = base.rpartition(".")[0]
    target = _join(base, node.module)
    found = [_join(target, a.name) for a in node.names if _join(target, a.name) in SOURCES]
    if len(found) < len(node.names):  # names from a module, not submodules
        found.append(target)
    return found, []


def _comment_lines(source: str) -> set:
    return {token.start[0] for token in tokenize.generate_tokens(io.StringIO(source).readline)
            if token.type == tokenize.COMMENT}


def _imports(module: str):
    """[(line, extension modules, outside modules, inside a function, explained by a comment)]."""
    path, package = SOURCES[module]
    source = open(path, encoding="utf-8").read()
    tree = ast.parse(source, path)
    comments = _comment_lines(source)
    nested = {id(n) for fn in ast.walk(tree) if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))
              for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            inner, outer = _resolve(module, package, node)
            explained = node.lineno in comments or node.lineno - 1 in comments
            out.append((node.lineno, inner, outer, id(node) in nested, explained))
    return out


def _graph():
    return {m: sorted({t for _, inner, _, _, _ in _imports(m) for t in inner if t != m}) for m in SOURCES}


def _cycle(graph):
    """One import cycle as a list of modules, or None."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in graph.get(m, ()):
            if state.get(t) == "open":
                return stack[stack.index(t):] + [t]
            if t not in state and (found := visit(t)):
                return found
        stack.pop()
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def _name(module):
    return module or "__init__"


def test_every_module_of_the_extension_has_a_layer():
    for module in SOURCES:
        layer(module)


def test_the_extension_imports_in_no_circle():
    cycle = _cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(map(_name, cycle))


def test_no_module_imports_one_of_a_higher_layer():
    upward = [f"{_name(m)} (layer {layer(m)}) imports {t} (layer {layer(t)})"
              for m, targets in _graph().items() for t in targets if layer(t) > layer(m)]
    assert not upward, "\n".join(upward)


def test_kernels_import_neither_blender_nor_the_add_on():
    bad = []
    for m in SOURCES:
        if m.split(".")[0] != "kernels":
            continue
        for line, inner, outer, _, _ in _imports(m):
            bad += [f"{m}:{line} imports {o}" for o in outer if o in BLENDER_MODULES or o.startswith("bl_")]
            bad += [f"{m}:{line} imports {t}" for t in inner if t.split(".")[0] != "kernels"]
    assert not bad, "\n".join(bad)


def _unexplained_deferred_imports(parts):
    return [f"{SOURCES[m][0]}:{line}" for m in SOURCES if m.split(".")[0] in parts
            for line, _, _, nested, explained in _imports(m) if nested and not explained]


def test_an_import_inside_a_function_says_why_in_a_comment():
    found = _unexplained_deferred_imports({"", "addon", "operators", "panels"})
    assert not found, "imports inside functions without a comment on the same or previous line:\n" + "\n".join(found)


def test_a_kernels_import_inside_a_function_says_why_in_a_comment():
    found = _unexplained_deferred_imports({"kernels"})
    assert not found, "imports inside functions without a comment on the same or previous line:\n" + "\n".join(found)
