#!/usr/bin/env python3
"""The house rules a compiler does not check (issue #24), for `make lint`:

- no source file over 800 lines of non-test code (a trailing `#[cfg(test)]` module,
  `tests.rs` files and the `tests/` and `benches/` folders do not count);
- no import circle between sibling modules: in every crate and every directory module,
  the modules that `crate::…`, `super::…` and local `child::…` paths reach form no cycle.
  A module may use its parent (that is how an `impl` is split over files), so edges to
  an ancestor are not counted;
- no role crate (actors, learner, broker) depending on another role crate, in any
  dependency table of its Cargo.toml.

Paths are read from the text, so a name reached only through a glob is not seen.
`--functions` also lists non-test functions over 120 lines (a goal of issue #24 that the
tree does not meet yet, so it is reported, not enforced).
Usage: scripts/check_layout.py [--functions] [ROOT]  (exit 1 with one line per problem)
"""

import pathlib
import re
import sys

MAX_LINES = 800
MAX_FN_LINES = 120
FN_RE = re.compile(r"^\s*(?:pub(?:\([a-z]+\))?\s+)?(?:const\s+)?(?:async\s+)?(?:unsafe\s+)?fn\s+([A-Za-z_][A-Za-z0-9_]*)")
SKIP_DIRS = {"target", "tests", "benches", "examples", ".git", ".libtorch"}
PATH_RE = re.compile(r"\b(crate|super)((?:::[A-Za-z_][A-Za-z0-9_]*)+)")
USE_RE = re.compile(r"^\s*(?:pub(?:\([a-z]+\))?\s+)?use\s+([A-Za-z_][A-Za-z0-9_]*)::", re.M)
ROLE_CRATES = ("actors", "learner", "broker")
DEP_TABLE_RE = re.compile(r"^\[(?:target\.[^\]]+\.)?(?:dev-|build-)?dependencies\]$")
MOD_RE = re.compile(r"^\s*(?:pub(?:\([a-z]+\))?\s+)?mod\s+([A-Za-z_][A-Za-z0-9_]*)\s*;", re.M)


def code_lines(text):
    lines = text.split("\n")
    for i, line in enumerate(lines):
        if line.startswith("#[cfg(test)]"):
            return i
    return len(lines)


def strip_comments(text):
    return "\n".join(l.split("//", 1)[0] for l in text.split("\n"))


def crate_modules(src):
    """Module path (tuple) -> file, for one crate's src folder."""
    mods = {}
    for f in src.rglob("*.rs"):
        rel = f.relative_to(src).with_suffix("").parts
        if rel[-1] in ("lib", "main") and len(rel) == 1:
            path = ()
        elif rel[-1] == "mod":
            path = rel[:-1]
        else:
            path = rel
        if "tests" in path or "bin" in path[:1]:
            continue
        mods[path] = f
    return mods


def resolve(mods, path):
    """The longest module prefix of `path` that exists."""
    while path and path not in mods:
        path = path[:-1]
    return path


def circles(mods):
    edges = {m: set() for m in mods}
    for m, f in mods.items():
        text = strip_comments(f.read_text(errors="replace"))
        text = text[: sum(len(l) + 1 for l in text.split("\n")[: code_lines(text)])]
        children = set(MOD_RE.findall(text))
        targets = []
        for root, rest in PATH_RE.findall(text):
            parts = tuple(rest.split("::")[1:])
            if root == "crate":
                targets.append(parts)
            else:
                # `super` is relative to the module; a mod.rs file is the module itself.
                base = m[:-1]
                while parts and parts[0] == "super":
                    base, parts = base[:-1], parts[1:]
                targets.append(base + parts)
        for child in USE_RE.findall(text):
            if child in children:
                targets.append(m + (child,))
        for t in targets:
            t = resolve(mods, t)
            if t and t != m and m[: len(t)] != t:
                edges[m].add(t)
    # Collapse to siblings at every level and look for cycles.
    problems = []
    parents = {m[:-1] for m in mods if m} | {()}
    for p in sorted(parents):
        kids = {m for m in mods if len(m) == len(p) + 1 and m[: len(p)] == p}
        graph = {k: set() for k in kids}
        for m, ts in edges.items():
            if m[: len(p)] != p or len(m) <= len(p):
                continue
            src = m[: len(p) + 1]
            for t in ts:
                if t[: len(p)] == p and len(t) > len(p) and t[: len(p) + 1] != src:
                    graph[src].add(t[: len(p) + 1])
        for comp in find_cycles(graph):
            inner = sorted(
                f"{'::'.join(a)} -> {'::'.join(b)}" for a in comp for b in graph[a] if b in comp
            )
            problems.append(inner)
    return problems


def find_cycles(graph):
    """One cycle per strongly connected component with more than one node (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def role_dependencies(manifest):
    """Role crates named in a Cargo.toml's dependency tables."""
    found, in_deps = [], False
    for line in manifest.read_text().split("\n"):
        line = line.strip()
        if line.startswith("["):
            in_deps = bool(DEP_TABLE_RE.match(line))
            continue
        name = re.split(r"[\s.=]", line, maxsplit=1)[0]
        if in_deps and name in ROLE_CRATES:
            found.append(name)
    return found


def long_functions(text):
    """(name, first line, length) of each function body over MAX_FN_LINES lines, found by
    brace matching on the text with comments stripped (string braces can fool it)."""
    lines = strip_comments(text).split("\n")[: code_lines(text)]
    out = []
    for i, line in enumerate(lines):
        m = FN_RE.match(line)
        if not m:
            continue
        depth, opened = 0, False
        for j in range(i, len(lines)):
            if not opened and ";" in lines[j] and "{" not in lines[j]:
                break  # a declaration without a body
            depth += lines[j].count("{") - lines[j].count("}")
            opened = opened or "{" in lines[j]
            if opened and depth <= 0:
                if j - i + 1 > MAX_FN_LINES:
                    out.append((m.group(1), i + 1, j - i + 1))
                break
    return out


def main():
    args = [a for a in sys.argv[1:] if a != "--functions"]
    functions = len(args) < len(sys.argv[1:])
    root = pathlib.Path(args[0] if args else ".").resolve()
    problems = []
    crates = [p.parent for p in root.rglob("Cargo.toml") if not (set(p.relative_to(root).parts) & SKIP_DIRS)]
    for crate in sorted(crates):
        src = crate / "src"
        if not src.is_dir():
            continue
        for f in sorted(src.rglob("*.rs")):
            if f.name == "tests.rs" or set(f.relative_to(src).parts) & SKIP_DIRS:
                continue
            text = f.read_text(errors="replace")
            n = code_lines(text)
            if functions:
                for fn, line, length in long_functions(text):
                    print(f"{f.relative_to(root)}:{line}: fn {fn} is {length} lines (goal {MAX_FN_LINES})")
            if n > MAX_LINES:
                problems.append(f"{f.relative_to(root)}: {n} lines of non-test code (at most {MAX_LINES})")
        name = crate.relative_to(root).as_posix() if crate != root else "askact"
        if crate.name in ROLE_CRATES:
            for dep in role_dependencies(crate / "Cargo.toml"):
                problems.append(f"{name}: the role crate depends on the role crate {dep}")
        for inner in circles(crate_modules(src)):
            problems.append(f"{name}: import circle: {', '.join(inner)}")
    for p in problems:
        print(p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
