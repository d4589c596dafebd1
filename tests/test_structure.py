# SPDX-License-Identifier: GPL-3.0-or-later
"""The shape of kanatani_addon/ (pure Python, ast and tokenize only; no bpy, nothing imported):

(a) the import graph (module-level and function-level, relative and absolute imports) has no circle;
(b) no function is longer than MAX_FUNCTION_LINES;
(c) no docstring or comment cites a file that a clone of the repository does not have (NOTES.md, ../shared).

The allow-lists name the known offenders that are not split yet. Do not add to them: fix the code instead.
"""

import ast
import functools
import io
import os
import pathlib
import re
import tokenize

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "kanatani_addon"
MAX_FUNCTION_LINES = 150

# Import circles still to be broken, as the sorted set of modules in each strongly connected component
# (none: keep it that way).
KNOWN_CIRCLES = set()
# Functions over MAX_FUNCTION_LINES in the Blender layer, as "module:function" (none).
KNOWN_LONG_BLENDER_FUNCTIONS = set()
# Other functions over MAX_FUNCTION_LINES not yet split into steps (none: keep it that way).
KNOWN_LONG_FUNCTIONS_NOT_YET_SPLIT = set()
# Files that cite something outside the repository (none).
KNOWN_OUTSIDE_CITATIONS = set()


@functools.cache
def _source(path):
    text = path.read_text()
    return text, ast.parse(text, filename=str(path))


@functools.cache
def _modules():
    """{dotted module name: path} of every .py file in the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _package_of(name, path):
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _imports(name, path, modules):
    """The package modules that ``name`` imports anywhere in its file (a name imported from a package
    counts as that submodule when it is one, else as the package)."""
    tree = _source(path)[1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in modules:
                    found.add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package_of(name, path)
                for _ in range(node.level - 1):
                    base = base.rpartition(".")[0]
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            if not target.startswith("kanatani_addon"):
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in modules:
                    found.add(sub)
                elif target in modules:
                    found.add(target)
    found.discard(name)
    return found


def _strongly_connected(graph):
    """Tarjan's strongly connected components of {node: set(successors)} with more than one node."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(tuple(sorted(comp)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _a_cycle(graph, component):
    """One import circle through the component, as a list of modules that returns to its start."""
    members = set(component)
    start = component[0]
    path, seen = [start], {start}
    while True:
        nxt = sorted(w for w in graph[path[-1]] if w in members)
        back = [w for w in nxt if w in path]
        if back:
            return path[path.index(back[0]) :] + [back[0]]
        w = next(w for w in nxt if w not in seen)
        path.append(w)
        seen.add(w)


@functools.cache
def _graph():
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def test_import_graph_has_no_circles():
    graph = _graph()
    circles = {}
    for comp in _strongly_connected(graph):
        circles[comp] = " -> ".join(_a_cycle(graph, comp))
    unknown = {c: text for c, text in circles.items() if c not in KNOWN_CIRCLES}
    assert not unknown, "import circles:\n" + "\n".join(unknown.values())
    # The allow-list does not go stale: every entry still is a circle (empty it when it is fixed).
    stale = KNOWN_CIRCLES - set(circles)
    assert not stale, f"fixed, remove from the allow-list: {sorted(stale)}"


def test_the_graph_reader_sees_function_level_and_relative_imports():
    graph = _graph()
    # grid_mode imports grid inside a function, relative two levels up.
    assert "kanatani_addon.nvector.grid" in graph["kanatani_addon.nvector.problem.grid_mode"]
    assert "kanatani_addon.nvector.problem.solve" in graph["kanatani_addon.nvector.problem"]
    fake = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    (comp,) = _strongly_connected(fake)
    assert comp == ("a", "b", "c") and _a_cycle(fake, comp) == ["a", "b", "c", "a"]


def _functions(tree):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


def test_no_function_is_longer_than_the_limit():
    long = {}
    for name, path in _modules().items():
        for fn in _functions(_source(path)[1]):
            n = fn.end_lineno - fn.lineno + 1
            if n > MAX_FUNCTION_LINES:
                long[f"{name}:{fn.name}"] = n
    known = KNOWN_LONG_BLENDER_FUNCTIONS | KNOWN_LONG_FUNCTIONS_NOT_YET_SPLIT
    unknown = {k: n for k, n in long.items() if k not in known}
    assert not unknown, f"functions over {MAX_FUNCTION_LINES} lines: {unknown}"
    stale = known - set(long)
    assert not stale, f"fixed, remove from the allow-list: {sorted(stale)}"


_URL = re.compile(r"\w+://\S+")
# A path-like token: something/with/slashes or a file name with an extension the repository uses.
_PATHLIKE = re.compile(
    r"(?<![\w.])(?:\.\./|\./|/)?(?:[\w-]+/)*[\w-]+\.(?:md|py|json|txt|toml|csv|png|zip)\b|(?<![\w.])\.\./[\w./-]+"
)


def _texts(path):
    """The docstrings and comments of a file, with their line numbers."""
    source, tree = _source(path)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                yield getattr(node, "lineno", 1), doc
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            yield tok.start[0], tok.string


def _repo_files():
    """Every file and folder of the working tree, as paths from the root (build output, caches left out)."""
    files = set()
    skip = {".git", ".venv", "dist", "out", ".cache", ".pytest_cache", "__pycache__"}
    for folder, dirs, names in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in skip]
        rel = pathlib.Path(folder).relative_to(ROOT)
        for n in dirs + names:
            files.add((rel / n).as_posix())
    return files


def _exists(ref, path, files, names):
    """Whether a cited file is in the repository: from the root, from the citing file's folder, as the
    tail of a repository path (e.g. blender/overlay.py), or by its bare name (noise.py)."""
    if ref.startswith("/") or ref.startswith("../"):
        here = (path.parent / ref).resolve() if ref.startswith("../") else pathlib.Path(ref)
        try:
            return here.relative_to(ROOT).as_posix() in files
        except ValueError:
            return False
    ref = ref.removeprefix("./")
    if ref in files or (path.parent / ref).relative_to(ROOT).as_posix() in files:
        return True
    if "/" not in ref:
        # A bare name: a module or a note must exist; "result.json" or "photo.png" are example names.
        return ref in names or not ref.endswith((".md", ".py"))
    return any(f.endswith("/" + ref) for f in files)


def test_no_module_cites_a_file_outside_the_repository():
    files = _repo_files()
    names = {f.rpartition("/")[2] for f in files}
    outside = {}
    for path in _modules().values():
        for line, text in _texts(path):
            for ref in _PATHLIKE.findall(_URL.sub("", text)):
                if not _exists(ref, path, files, names):
                    outside.setdefault(path.relative_to(ROOT).as_posix(), []).append(f"{ref} (line {line})")
    unknown = {k: v for k, v in outside.items() if k not in KNOWN_OUTSIDE_CITATIONS}
    assert not unknown, "citations of files outside the repository:\n" + "\n".join(
        f"{k}: {', '.join(v)}" for k, v in sorted(unknown.items())
    )
    stale = KNOWN_OUTSIDE_CITATIONS - set(outside)
    assert not stale, f"fixed, remove from the allow-list: {sorted(stale)}"
