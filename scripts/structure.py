#!/usr/bin/env python3
"""The package's structure, measured from its source: import cycles among its modules
(imports inside functions counted too), function-local imports of its own modules, and
files and functions longer than the limits.

    python scripts/structure.py [src/actionspace] [--max-file 600] [--max-func 80]

Prints one line per finding and a summary line; exits 0.  ``tests/test_structure.py``
holds the package to: no cycle, at most 15 function-local imports of its own modules
(lazy imports of heavy optional packages, such as matplotlib or ray, are not counted:
they are not the package's), no file over 600 lines and no function over 80.
"""

from __future__ import annotations

import argparse
import ast
import os
import sys


def module_name(root: str, path: str) -> str:
    rel = os.path.relpath(path, os.path.dirname(root))[:-3].replace(os.sep, ".")
    return rel[:-9] if rel.endswith(".__init__") else rel


def _targets(mod: str, node, is_pkg: bool) -> list[str]:
    """The modules an import statement may name: the module and each module.name."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = mod.split(".")
    if node.level:
        base = base if is_pkg else base[:-1]
        base = base[: len(base) - (node.level - 1)]
        prefix = ".".join(base + ([node.module] if node.module else []))
    else:
        prefix = node.module or ""
    return [prefix] + [f"{prefix}.{a.name}" for a in node.names]


def _in_function(node, parents: dict) -> bool:
    p = parents.get(node)
    while p is not None:
        if isinstance(p, (ast.FunctionDef, ast.AsyncFunctionDef)):
            return True
        p = parents.get(p)
    return False


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges.get(start, ()))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def measure(root: str, max_file: int = 600, max_func: int = 80) -> dict:
    """{"cycles", "local_imports", "long_files", "long_functions"} of the package at
    ``root``; module names relative to its parent folder (``actionspace.api``)."""
    root = os.path.abspath(root)
    files = [os.path.join(d, f) for d, _, fs in os.walk(root) for f in fs if f.endswith(".py")]
    mods = {module_name(root, f): f for f in files}
    edges: dict[str, set[str]] = {}
    local, long_files, long_funcs = [], [], []
    for mod, path in sorted(mods.items()):
        src = open(path, encoding="utf-8").read()
        n = src.count("\n") + 1
        if n > max_file:
            long_files.append((n, os.path.relpath(path)))
        tree = ast.parse(src)
        parents = {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > max_func:
                    long_funcs.append((length, f"{os.path.relpath(path)}:{node.lineno} "
                                               f"{node.name}"))
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            targets = [t for t in _targets(mod, node, path.endswith("__init__.py"))
                       if t in mods and t != mod]
            if not targets:
                continue
            edges.setdefault(mod, set()).update(targets)
            if _in_function(node, parents):
                local.append(f"{os.path.relpath(path)}:{node.lineno}")
    return {"cycles": _cycles(edges), "local_imports": local, "long_files": long_files,
            "long_functions": long_funcs}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("root", nargs="?", default="src/actionspace")
    ap.add_argument("--max-file", type=int, default=600)
    ap.add_argument("--max-func", type=int, default=80)
    a = ap.parse_args()
    pkg = os.path.basename(os.path.abspath(a.root))
    m = measure(a.root, a.max_file, a.max_func)
    for comp in m["cycles"]:
        names = ", ".join(c[len(pkg) + 1:] if c.startswith(pkg + ".") else c for c in comp)
        print(f"import cycle of {len(comp)} modules: {names}")
    for where in m["local_imports"]:
        print(f"function-local import of the package's own module: {where}")
    for n, path in m["long_files"]:
        print(f"long file: {path} ({n} lines > {a.max_file})")
    for n, where in m["long_functions"]:
        print(f"long function: {where} ({n} lines > {a.max_func})")
    print(f"summary: {len(m['cycles'])} import cycle(s); {len(m['local_imports'])} "
          f"function-local imports of {pkg}'s own modules; {len(m['long_files'])} file(s) "
          f"over {a.max_file} lines; {len(m['long_functions'])} function(s) over "
          f"{a.max_func} lines")
    return 0


if __name__ == "__main__":
    sys.exit(main())
