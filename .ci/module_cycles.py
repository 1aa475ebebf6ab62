#!/usr/bin/env python3
"""Fail (exit 1) when the Cargo workspace has a dependency cycle.

1. Crate level: path dependencies between workspace packages. A cycle through
   [dependencies]/[build-dependencies] is an error, and so is one that needs a
   [dev-dependencies] edge (a lower crate dev-depending on a higher one). The one
   exception is a dev-only test-support package (`publish = false`, and a
   dev-dependency of the others only, never a normal or build one): a dev-dependency
   edge into it is no layering arrow, as no build of the crate it serves links it.
   It may depend on that crate (its unit tests then see a second copy of the crate,
   whose types do not match their own: a compile error, not a silent one).
2. Module level, per crate (the lib and each bin): every module's "folder" is its
   first path segment below the crate root (`servo::cartesian::vision` -> `servo`).
   A file in folder A that names `crate::B::..` (or `super::..` resolving into B)
   gives the edge A -> B. A strongly connected component of more than one folder is
   reported with the files and lines that create each edge inside it.

Usage: python3 .ci/module_cycles.py [REPO_ROOT] [--edges] [--dot] [--selftest]
  --edges  also print every folder edge `crate: A -> B (n refs)`
  --dot    print the folder graphs as Graphviz DOT on stdout (report goes to stderr)
Comments (doc comments and intra-doc links included) and string/char literals are
ignored; code in `#[cfg(test)]` modules counts like any other code.
"""
import argparse
import bisect
import glob
import os
import re
import sys
import tempfile
import tomllib
from collections import defaultdict

MAX_LOCS = 5  # file:line locations shown per edge

# ---------------------------------------------------------------- crate level

DEP_TABLES = ("dependencies", "build-dependencies", "dev-dependencies")


def load_workspace(root):
    """Return {package_name: (dir, manifest)} for the root package and every member."""
    with open(os.path.join(root, "Cargo.toml"), "rb") as f:
        top = tomllib.load(f)
    ws = top.get("workspace", {})
    excluded = {os.path.normpath(os.path.join(root, e)) for e in ws.get("exclude", [])}
    dirs = [root] if "package" in top else []
    for pat in ws.get("members", []):
        for d in sorted(glob.glob(os.path.join(root, pat))):
            d = os.path.normpath(d)
            if d not in excluded and os.path.isfile(os.path.join(d, "Cargo.toml")):
                dirs.append(d)
    pkgs = {}
    for d in dirs:
        with open(os.path.join(d, "Cargo.toml"), "rb") as f:
            man = tomllib.load(f)
        if "package" in man:
            pkgs[man["package"]["name"]] = (os.path.normpath(d), man)
    return top, pkgs


def crate_edges(root, top, pkgs):
    """Yield (from_pkg, to_pkg, table) for each path dependency between packages."""
    by_dir = {d: name for name, (d, _) in pkgs.items()}
    ws_deps = top.get("workspace", {}).get("dependencies", {})
    for name, (d, man) in pkgs.items():
        for t in [man] + list(man.get("target", {}).values()):
            for kind in DEP_TABLES:
                for key, spec in t.get(kind, {}).items():
                    if not isinstance(spec, dict):
                        continue
                    base = d
                    if spec.get("workspace") is True:  # `foo.workspace = true`
                        spec, base = ws_deps.get(key, {}), root
                    if isinstance(spec, dict) and "path" in spec:
                        target = by_dir.get(os.path.normpath(os.path.join(base, spec["path"])))
                        if target and target != name:
                            yield name, target, kind


def dev_only(pkgs, edges):
    """Packages with `publish = false` that are only ever dev-dependencies."""
    linked = {b for _, b, kind in edges if kind != "dev-dependencies"}
    return {name for name, (_, man) in pkgs.items()
            if man["package"].get("publish") is False and name not in linked}


def check_crates(root):
    top, pkgs = load_workspace(root)
    edges = list(crate_edges(root, top, pkgs))
    support = dev_only(pkgs, edges)
    normal, full = defaultdict(set), defaultdict(set)
    for a, b, kind in edges:
        if kind == "dev-dependencies" and b in support:
            continue  # test support: no layering arrow (see the module docstring)
        full[a].add(b)
        if kind != "dev-dependencies":
            normal[a].add(b)
    errors = []
    for label, graph in (("", normal), (" (through dev-dependencies)", full)):
        for scc in sccs(sorted(pkgs), graph):
            if len(scc) > 1 and not any(set(scc) <= set(e[1]) for e in errors):
                errors.append((label, scc))
    for label, scc in errors:
        print(f"error: crate dependency cycle{label}: {', '.join(sorted(scc))}")
        for a in sorted(scc):
            for b in sorted(full[a] & set(scc)):
                print(f"    {a} -> {b}{'' if b in normal[a] else '  [dev]'}")
    if not errors:
        n = sum(len(v) for v in full.values())
        kit = f" (test support, dev-only: {', '.join(sorted(support))})" if support else ""
        print(f"workspace: {len(pkgs)} packages, {n} path dependencies, no crate cycles{kit}")
    return pkgs, bool(errors)


def sccs(nodes, graph):
    """Tarjan's strongly connected components, iterative."""
    index, low, on, stack, out, work = {}, {}, set(), [], [], []

    def push(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        work.append((v, iter(sorted(graph.get(v, ())))))

    for start in nodes:
        if start in index:
            continue
        push(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    push(w)
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = stack[stack.index(v):]
                    del stack[stack.index(v):]
                    on.difference_update(comp)
                    out.append(comp)
    return out

# --------------------------------------------------------------- module level

LEXER = re.compile(r"""
    (?P<line>//[^\n]*)
  | (?P<block>/\*)
  | (?P<raw>(?<!\w)[bc]?r(?P<hashes>\#*)")
  | (?P<str>(?:(?<!\w)[bc])?")
  | (?P<char>(?<!\w)b?'(?:\\(?:x[0-9a-fA-F]{2}|u\{[0-9a-fA-F_]{1,6}\}|.)|[^\\'\n])')
""", re.X)


def blank(s):
    return re.sub(r"[^\n]", " ", s)


def strip_code(text):
    """Blank comments and literal contents, keeping offsets, newlines and quotes."""
    out, pos = [], 0
    while (m := LEXER.search(text, pos)):
        out.append(text[pos:m.start()])
        s = m.start()
        if m.group("line"):
            e = m.end(); out.append(blank(text[s:e]))
        elif m.group("block"):
            depth, e = 1, m.end()
            while depth and e < len(text):
                if text.startswith("/*", e):
                    depth += 1; e += 2
                elif text.startswith("*/", e):
                    depth -= 1; e += 2
                else:
                    e += 1
            out.append(blank(text[s:e]))
        elif m.group("raw"):
            close = '"' + m.group("hashes")
            e = text.find(close, m.end())
            e = len(text) if e < 0 else e + len(close)
            out.append(m.group("raw") + blank(text[m.end():e - len(close)]) + close)
        elif m.group("str"):
            e = m.end()
            while e < len(text) and text[e] != '"':
                e += 2 if text[e] == "\\" else 1
            e = min(e + 1, len(text))
            out.append(m.group("str") + blank(text[m.end():e - 1]) + '"')
        else:  # char literal
            e = m.end(); out.append(blank(text[s:e]))
        pos = e
    out.append(text[pos:])
    return "".join(out)


IDENT = r"(?:r\#)?[A-Za-z_]\w*"
SCAN = re.compile(rf"""
    (?P<mod>\bmod\s+(?P<mname>{IDENT})\s*(?P<mterm>[;{{]))
  | (?P<open>\{{) | (?P<close>\}})
  | (?P<crate>(?<![\w:])\$?crate\s*::\s*)
  | (?P<super>(?<![\w:$])super(?:\s*::\s*super)*\s*::\s*)
""", re.X)
PATH_ATTR = re.compile(r'#\s*\[\s*path\s*=\s*"([^"]*)"\s*\]')


def first_segments(code, pos):
    """Idents that start the path/use-tree at `code[pos:]`: `a::..` or `{a::X, b}`."""
    m = re.compile(rf"\s*({IDENT}|\{{)").match(code, pos)
    if not m:
        return []
    if m.group(1) != "{":
        return [(m.group(1).removeprefix("r#"), m.start(1))]
    segs, depth, i = [], 1, m.end()
    item_start = True
    while i < len(code) and depth:
        c = code[i]
        if c == "{":
            depth += 1
        elif c == "}":
            depth -= 1
        elif c == "," and depth == 1:
            item_start = True
        elif item_start and depth == 1 and not c.isspace():
            im = re.compile(IDENT).match(code, i)
            if im:
                segs.append((im.group().removeprefix("r#"), i))
                i = im.end() - 1
            item_start = False
        i += 1
    return segs


def scan_file(path, modpath):
    """Return (mod declarations, references) of one file.

    decls: (name, inline-module names enclosing it, #[path] or None)
    refs:  (source module path, target module path prefix, line); a prefix of
           length 1 is a candidate top-level module, checked by the caller.
    """
    with open(path, encoding="utf-8", errors="replace") as f:
        text = f.read()
    code = strip_code(text)
    starts = [0] + [i + 1 for i, c in enumerate(code) if c == "\n"]

    def line_of(off):
        return bisect.bisect_right(starts, off)

    decls, refs, braces = [], [], []  # braces: inline module name or None per `{`
    for m in SCAN.finditer(code):
        inline = [b for b in braces if b]
        here = modpath + inline
        if m.group("mod"):
            name = m.group("mname").removeprefix("r#")
            if m.group("mterm") == "{":
                braces.append(name)
            else:
                prev = max(code.rfind(c, 0, m.start()) for c in ";{}")
                attr = PATH_ATTR.search(code, prev + 1, m.start())
                decls.append((name, inline, text[attr.start(1):attr.end(1)] if attr else None))
        elif m.group("open"):
            braces.append(None)
        elif m.group("close"):
            if braces:
                braces.pop()
        elif re.search(r"\(\s*in\s*$", code[max(0, m.start() - 20):m.start()]):
            continue  # a `pub(in crate::x)` visibility is no dependency
        elif m.group("crate"):
            for seg, off in first_segments(code, m.end()):
                refs.append((here, [seg], line_of(off)))
        else:
            ups = m.group("super").count("super")
            if ups > len(here):
                continue
            base = here[:len(here) - ups]
            if base:
                refs.append((here, base, line_of(m.start())))
            else:
                for seg, off in first_segments(code, m.end()):
                    refs.append((here, [seg], line_of(off)))
    return decls, refs


def crate_roots(pkg_dir, man):
    """[(label, root file)] for the lib and each bin of a package."""
    src = os.path.join(pkg_dir, "src")
    roots = []
    lib = os.path.join(pkg_dir, man.get("lib", {}).get("path", "src/lib.rs"))
    if os.path.isfile(lib):
        roots.append(("lib", lib))
    bins = {os.path.normpath(os.path.join(pkg_dir, b["path"])): b.get("name", "?")
            for b in man.get("bin", []) if "path" in b}
    if os.path.isfile(os.path.join(src, "main.rs")):
        bins.setdefault(os.path.join(src, "main.rs"), man["package"]["name"])
    for f in sorted(glob.glob(os.path.join(src, "bin", "*.rs"))):
        bins.setdefault(f, os.path.basename(f)[:-3])
    for f in sorted(glob.glob(os.path.join(src, "bin", "*", "main.rs"))):
        bins.setdefault(f, os.path.basename(os.path.dirname(f)))
    roots += [(f"bin {name}", f) for f, name in sorted(bins.items(), key=lambda kv: kv[1])]
    return roots


def walk_tree(root_file, seen):
    """Follow `mod` declarations from a crate root: [(file, module path)]."""
    out, queue = [], [(os.path.normpath(root_file), [], os.path.dirname(root_file))]
    while queue:
        path, modpath, child_dir = queue.pop(0)
        if any(path == o[0] for o in out):
            continue  # a #[path] loop
        seen.add(path)
        decls, refs = scan_file(path, modpath)
        out.append((path, modpath, refs))
        for name, inline, attr in decls:
            d = os.path.join(child_dir, *inline)
            if attr:
                cands = [os.path.join(os.path.dirname(path) if not inline else d, attr)]
            else:
                cands = [os.path.join(d, name + ".rs"), os.path.join(d, name, "mod.rs")]
            for c in cands:
                if os.path.isfile(c):
                    c = os.path.normpath(c)
                    is_mod_rs = os.path.basename(c) == "mod.rs" or attr
                    sub = os.path.dirname(c) if is_mod_rs else c[:-3]
                    queue.append((c, modpath + inline + [name], sub))
                    break
    return out


def check_modules(pkg_name, pkg_dir, man, repo_root, args, dot_out):
    """Check every crate of one package; return True if a cycle was found."""
    src, seen, units, failed = os.path.join(pkg_dir, "src"), set(), [], False
    for label, root_file in crate_roots(pkg_dir, man):
        units.append((pkg_name if label == "lib" else f"{pkg_name} ({label})",
                      walk_tree(root_file, seen)))
    orphans = [f for f in sorted(glob.glob(os.path.join(src, "**", "*.rs"), recursive=True))
               if os.path.normpath(f) not in seen
               and not os.path.relpath(f, src).startswith("bin" + os.sep)]
    if orphans and units and units[0][0] == pkg_name:
        print(f"note: {pkg_name}: {len(orphans)} file(s) not declared by any `mod`, "
              f"mapped by path: " + ", ".join(os.path.relpath(f, repo_root) for f in orphans))
        for f in orphans:  # file-system rules: a/b.rs and a/b/mod.rs -> a::b
            mp = os.path.relpath(f, src)[:-3].split(os.sep)
            mp = mp[:-1] if mp[-1] == "mod" else mp
            units[0][1].append((f, mp, scan_file(f, mp)[1]))
    for unit, files in units:
        top = {mp[0] for _, mp, _ in files if mp}
        top |= {src_mp[0] for _, _, refs in files for src_mp, _, _ in refs if src_mp}
        edges = defaultdict(list)  # (A, B) -> [(file, line)]
        for path, _, refs in files:
            rel = os.path.relpath(path, repo_root)
            for here, target, line in refs:
                if here and target[0] in top and target[0] != here[0]:
                    edges[(here[0], target[0])].append((rel, line))
        graph = defaultdict(set)
        for a, b in edges:
            graph[a].add(b)
        comps = [sorted(c) for c in sccs(sorted(top), graph) if len(c) > 1]
        if args.edges:
            for (a, b), locs in sorted(edges.items()):
                print(f"{unit}: {a} -> {b} ({len(locs)} refs)")
        if dot_out is not None:
            dot_out.append(f'digraph "{unit}" {{\n  rankdir=LR; node [shape=box];')
            dot_out += [f'  "{n}";' for n in sorted(top)]
            for (a, b), locs in sorted(edges.items()):
                red = " color=red" if any(a in c and b in c for c in comps) else ""
                dot_out.append(f'  "{a}" -> "{b}" [label={len(locs)}{red}];')
            dot_out.append("}")
        if not comps:
            print(f"{unit}: {len(top)} folders, {len(edges)} edges, no cycles")
            continue
        failed = True
        for comp in comps:
            print(f"error: {unit}: module folders in a cycle ({len(comp)}): {', '.join(comp)}")
            inner = [(k, v) for k, v in edges.items() if k[0] in comp and k[1] in comp]
            print("  edges inside the cycle, fewest references (easiest to cut) first:")
            for (a, b), locs in sorted(inner, key=lambda kv: (len(kv[1]), kv[0])):
                print(f"    {a} -> {b} ({len(locs)} refs)")
                for rel, line in locs[:MAX_LOCS]:
                    print(f"        {rel}:{line}")
                if len(locs) > MAX_LOCS:
                    print(f"        ... and {len(locs) - MAX_LOCS} more")
    return failed


def run(root, args):
    root = os.path.abspath(root)
    dot_out = [] if args.dot else None
    real_stdout = sys.stdout
    if args.dot:
        sys.stdout = sys.stderr
    try:
        pkgs, failed = check_crates(root)
        for name, (d, man) in sorted(pkgs.items()):
            failed |= check_modules(name, d, man, root, args, dot_out)
    finally:
        sys.stdout = real_stdout
    if dot_out is not None:
        print("\n".join(dot_out))
    return 1 if failed else 0

# ------------------------------------------------------------------ self-test


def _selftest():
    import contextlib
    import io

    def expect(cond, out):
        if not cond:
            raise SystemExit(f"selftest FAILED; output was:\n{out}")

    def check(files):
        with tempfile.TemporaryDirectory() as tmp:
            for rel, body in files.items():
                os.makedirs(os.path.dirname(os.path.join(tmp, rel)), exist_ok=True)
                with open(os.path.join(tmp, rel), "w") as f:
                    f.write(body)
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                rc = run(tmp, argparse.Namespace(dot=False, edges=True))
            return rc, buf.getvalue()

    base = {
        "Cargo.toml": '[package]\nname = "fake"\nversion = "0.1.0"\n',
        "src/lib.rs": "//! Docs about crate::x.\npub mod a;\npub mod b;\npub mod x;\npub struct Root;\n",
        "src/x.rs": "pub struct X;\n",
        "src/a.rs": "use crate::{b::c::C, Root};\n// use crate::x::X;\n"
                    "/// See [`crate::x::X`].\npub fn f() -> &'static str { \"crate::x::X\" }\n"
                    "const Q: char = '\"'; const R: &str = r#\"crate::x\"#; /* crate::x /* nested */ crate::x */\n",
        "src/b/mod.rs": "pub mod c;\n#[path = \"odd/name.rs\"]\nmod d;\n",
        "src/b/odd/name.rs": "use crate::x::X;\n",  # #[path] module: still folder b
        "src/b/c.rs": "pub struct C;\nfn g<'a>(s: &'a str) { let _ = super::super::a::f(); }\n"
                      "#[cfg(test)]\nmod tests {\n    use super::super::super::x::X;\n}\n",
    }
    rc, out = check(base)
    expect(rc == 1, out)
    expect("folders in a cycle (2): a, b" in out, out)
    expect("src/a.rs:1" in out and "src/b/c.rs:2" in out, out)
    expect("fake: a -> x" not in out, out)       # comment, doc link, strings: ignored
    expect("fake: b -> x (2 refs)" in out, out)  # #[cfg(test)] inline mod and #[path] count

    acyclic = dict(base)
    acyclic["src/b/c.rs"] = "pub struct C;\nuse self::inner::I;\nmod inner { pub struct I; }\n"
    rc, out = check(acyclic)
    expect(rc == 0 and "fake: 3 folders, 2 edges, no cycles" in out, out)

    ws = {"Cargo.toml": '[workspace]\nmembers = ["p/*"]\n[workspace.dependencies]\n'
                        'lo = { path = "p/lo" }\nhi = { path = "p/hi" }\n',
          "p/lo/Cargo.toml": '[package]\nname = "lo"\n[dev-dependencies]\nhi.workspace = true\n',
          "p/hi/Cargo.toml": '[package]\nname = "hi"\n[dependencies]\nlo = { path = "../lo" }\n',
          "p/lo/src/lib.rs": "", "p/hi/src/lib.rs": ""}
    rc, out = check(ws)
    expect(rc == 1 and "crate dependency cycle (through dev-dependencies): hi, lo" in out, out)
    # A dev-only test-support package may depend on the crates it serves...
    kit = dict(ws)
    kit["Cargo.toml"] += 'kit = { path = "p/kit" }\n'
    kit["p/kit/Cargo.toml"] = ('[package]\nname = "kit"\npublish = false\n'
                               '[dependencies]\nlo.workspace = true\n')
    kit["p/kit/src/lib.rs"] = ""
    kit["p/lo/Cargo.toml"] = '[package]\nname = "lo"\n[dev-dependencies]\nkit.workspace = true\n'
    rc, out = check(kit)
    expect(rc == 0 and "test support, dev-only: kit" in out, out)
    # ... but not once it is published, or a normal dependency of anything.
    kit["p/kit/Cargo.toml"] = kit["p/kit/Cargo.toml"].replace("publish = false\n", "")
    rc, out = check(kit)
    expect(rc == 1 and "(through dev-dependencies): kit, lo" in out, out)
    kit["p/kit/Cargo.toml"] += "publish = false\n"  # in [dependencies]: not the package's
    rc, out = check(kit)
    expect(rc == 1, out)
    kit["p/kit/Cargo.toml"] = ('[package]\nname = "kit"\npublish = false\n'
                               '[dependencies]\nlo.workspace = true\n')
    kit["p/hi/Cargo.toml"] += "kit.workspace = true\n"
    rc, out = check(kit)
    expect(rc == 1 and "(through dev-dependencies): kit, lo" in out, out)
    ws["p/lo/Cargo.toml"] = '[package]\nname = "lo"\n'
    rc, out = check(ws)
    expect(rc == 0, out)
    print("selftest: ok")
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", nargs="?", default=".", help="repository root (default: .)")
    ap.add_argument("--dot", action="store_true", help="print folder graphs as Graphviz DOT")
    ap.add_argument("--edges", action="store_true", help="print every folder edge")
    ap.add_argument("--selftest", action="store_true", help="run the built-in self-test")
    args = ap.parse_args()
    sys.exit(_selftest() if args.selftest else run(args.root, args))


if __name__ == "__main__":
    main()
