"""The code version a stage's output depends on: a digest of the source it can run.

For a stage function ``module:function`` that is the function's own source, then every module of ``thermalbench``
and ``baselines`` it imports (also inside functions, where the toolkit imports lazily) and, transitively, what
those import; a module that imports ``baselines`` at all brings the whole package (the method registry imports
its methods by name). An edit to the harness's leaderboard code then makes the tables again and leaves the
trainings cached; an edit to the synthetic generator makes every stage new.

Found by reading the sources (``ast``), not by importing them; the frozen benchmark configs
(``thermalbench/configs/*.yaml``) go into every stage's digest.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
from functools import cache
from pathlib import Path

PACKAGES = ("thermalbench", "baselines")


@cache
def _package_root(pkg: str) -> Path | None:
    spec = importlib.util.find_spec(pkg)
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def _module_file(name: str) -> Path | None:
    """The source file of module ``name`` of our packages (None: another package, or no such module)."""
    top = name.split(".")[0]
    if top not in PACKAGES:
        return None
    root = _package_root(top)
    if root is None:
        return None
    rel = Path(*name.split(".")[1:])
    for cand in (root / rel / "__init__.py", (root / rel).with_suffix(".py")):
        if cand.is_file():
            return cand
    return None


def _imports(tree: ast.AST, module: str) -> set[str]:
    """Every module of our packages that ``tree`` (of ``module``) imports, at any depth of the code."""
    found: set[str] = set()
    package = module if _module_file(module) and str(_module_file(module)).endswith("__init__.py") \
        else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                src = ".".join(base + ([node.module] if node.module else []))
            else:
                src = node.module or ""
            found.add(src)
            found.update(f"{src}.{a.name}" for a in node.names)  # ``from pkg import module``
    return {m for m in found if _module_file(m) is not None}


@cache
def _parsed(path: Path) -> ast.Module:
    return ast.parse(path.read_bytes(), str(path))


def _closure(start: set[str]) -> set[str]:
    seen: set[str] = set()
    todo = list(start)
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [".".join(parts[:k]) for k in range(1, len(parts)) if ".".join(parts[:k]) not in seen]  # parents
        f = _module_file(m)
        if f is not None:
            todo += sorted(_imports(_parsed(f), m) - seen)
    if any(m.split(".")[0] == "baselines" for m in seen):  # the registry imports its methods by name
        root = _package_root("baselines")
        if root is not None:
            seen |= {"baselines." + ".".join(p.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
                     for p in root.rglob("*.py") if "__pycache__" not in p.parts}
    return seen


def stage_code_digest(fn: str) -> str:
    """sha256 of what the stage function ``module:function`` can run (see the module docstring)."""
    module, attr = fn.split(":")
    path = _module_file(module)
    h = hashlib.sha256(fn.encode())
    if path is None:  # a function outside our packages (a test's): its whole module
        spec = importlib.util.find_spec(module)
        origin = Path(spec.origin) if spec and spec.origin else None
        if origin is not None and origin.is_file():
            h.update(origin.read_bytes())
        return h.hexdigest()
    tree = _parsed(path)
    funcs = [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name == attr]
    own = ast.unparse(funcs[0]) if funcs else path.read_text()
    h.update(own.encode())
    start = _imports(funcs[0], module) if funcs else _imports(tree, module)
    start |= {m for m in _imports(ast.Module([n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))], []),
                                  module)}  # the module's own top-level imports
    # the helpers of the same module it calls by name (``dataset_of``, ``_resolve``, and theirs) and the module
    # constants it reads (``RUNOUT_S``, ``DS``)
    defs = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    consts = {t.id: n for n in tree.body if isinstance(n, (ast.Assign, ast.AnnAssign))
              for t in (n.targets if isinstance(n, ast.Assign) else [n.target]) if isinstance(t, ast.Name)}
    used: set[str] = set()
    todo = [funcs[0]] if funcs else []
    while todo:
        for name in sorted({n.id for n in ast.walk(todo.pop()) if isinstance(n, ast.Name)} - used):
            used.add(name)
            if name in defs and name != attr:
                todo.append(defs[name])
    for name in sorted(used):
        if name in defs and name != attr:
            h.update(ast.unparse(defs[name]).encode())
            start |= _imports(defs[name], module)
        elif name in consts:
            h.update(ast.unparse(consts[name]).encode())
    for m in sorted(_closure(start)):
        f = _module_file(m)
        if f is not None:
            h.update(m.encode() + b"\0" + f.read_bytes())
    root = _package_root("thermalbench")
    for cfg in sorted(root.glob("configs/*.yaml")) if root else []:  # the frozen benchmark configs it may read
        h.update(cfg.name.encode() + b"\0" + cfg.read_bytes())
    return h.hexdigest()


def modules_of(fn: str) -> list[str]:
    """The modules of our packages whose source goes into ``fn``'s digest (for a maintainer's check)."""
    module, attr = fn.split(":")
    path = _module_file(module)
    if path is None:
        return []
    tree = _parsed(path)
    funcs = [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name == attr]
    start = _imports(funcs[0] if funcs else tree, module)
    return sorted(m for m in _closure(start) if _module_file(m) is not None)


__all__ = ["modules_of", "stage_code_digest"]
