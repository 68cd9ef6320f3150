"""The project's own import graph, read with `ast`: which part imports which, where the imports sit, and whether
the parts stack into layers (issue 38, part 2). `tests/test_layers.py` holds the allowed order to it.

A part is a top-level package (`schemas`, `recorder`, `replay`, `evaluator`) or a direct child of `vptwin_rt`
(`vptwin_rt.errors`, `vptwin_rt.runtime`, ...). Every import of one of our modules counts, at the top of a
module or inside a function; only imports under `if TYPE_CHECKING:` are left out (they never run).

    .venv/bin/python scripts/import_layers.py            # parts, edges, cycles, layers, upward imports
    .venv/bin/python scripts/import_layers.py --edges    # ... and every import behind each edge
    .venv/bin/python scripts/import_layers.py --packages --root ../other-checkout   # by package, another tree
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("schemas", "recorder", "replay", "evaluator", "vptwin_rt")

# The allowed order, bottom first: (name, parts, what they are). A part may import parts of its own layer or of
# layers below, never above; and parts form no cycle, nor do modules. docs/layers.md draws this.
LAYERS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("format", ("schemas",),
     "the log format: messages, topics, records, tables, file names, the codec, MCAP framing, the log's errors"),
    ("base", ("vptwin_rt", "vptwin_rt.errors", "vptwin_rt.files", "vptwin_rt.progress", "vptwin_rt.provenance",
              "vptwin_rt.schema_check", "vptwin_rt.scaleout", "vptwin_rt.weights_io", "vptwin_rt.device"),
     "helpers every part shares: errors, content hashes and atomic files, progress, provenance, job fan-out, "
     "the torch device"),
    ("write", ("recorder",), "writes logs: the crash-safe writer, signals, recovery, importers"),
    ("read", ("replay",), "reads logs: the bounded reader, typed decoding, validation, info, exporters"),
    ("libraries", ("vptwin_rt.world", "vptwin_rt.predictor", "vptwin_rt.twin", "vptwin_rt.bus", "evaluator",
                   "vptwin_rt.planner", "vptwin_rt.policy", "vptwin_rt.bench.plan"),
     "the simulated worlds (recording from them too), the predictors, the twin, the bus, metrics and reports, "
     "the planner, the policy, the bench's scales"),
    ("configs", ("vptwin_rt.config", "vptwin_rt.cli"), "one config object per step, and the verb registry"),
    ("steps", ("replay.runner", "vptwin_rt.planner.run", "vptwin_rt.runtime", "vptwin_rt.bench",
               "vptwin_rt.critic", "vptwin_rt.view"),
     "what runs a step from its config: replay, plan, the runtime nodes, the bench, the critic, the viewer"),
    ("verbs", ("vptwin_rt.verbs",), "the command line's thin shells"),
)

# A part is a top-level package or a direct child of `vptwin_rt`, except these modules, each a part of its own:
# a step that runs above the library of its own package.
OWN_PARTS: dict[str, str] = {
    "replay.runner": "`vptwin replay` runs predictor plugins over logs; the rest of replay is the reader they use",
    "vptwin_rt.planner.run": "`vptwin plan` drives trials in process, through the runtime or with a policy, all "
                             "of which use the planner's library",
    "vptwin_rt.bench.plan": "the bench's scales: data the bench's config checks against, below the configs the "
                            "bench's protocol builds",
}


@dataclass(frozen=True)
class Import:
    source: str  # the importing module, dotted
    target: str  # the imported module, dotted (the deepest of ours the statement names)
    line: int
    lazy: bool  # inside a function (or a class body): runs when called, hidden from a reader of the top


def part_of(module: str, own_parts: bool = True) -> str:
    """The part a dotted module belongs to (`own_parts=False`: by package alone, the modules of OWN_PARTS too)."""
    if own_parts:
        for name in OWN_PARTS:
            if module == name or module.startswith(name + "."):
                return name
    pieces = module.split(".")
    if pieces[0] == "vptwin_rt" and len(pieces) > 1:
        return ".".join(pieces[:2])
    return pieces[0]


def module_name(path: Path, root: Path = ROOT) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_ours(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _resolve_from(node: ast.ImportFrom, module: str, is_package: bool) -> str | None:
    if not node.level:
        return node.module
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _targets(node: ast.Import | ast.ImportFrom, module: str, is_package: bool, known: set[str]) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names if _is_ours(alias.name)]
    base = _resolve_from(node, module, is_package)
    if not base or not _is_ours(base):
        return []
    out = []
    for alias in node.names:
        sub = f"{base}.{alias.name}"
        out.append(sub if sub in known else base)  # `from vptwin_rt import errors` names a module
    return sorted(set(out))


def module_imports(path: Path, module: str, known: set[str]) -> list[Import]:
    tree = ast.parse(path.read_text(), str(path))
    is_package = path.name == "__init__.py"
    found: list[Import] = []

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for sub in child.orelse:
                    visit_stmt(sub, lazy)
                continue
            visit_stmt(child, lazy)

    def visit_stmt(child: ast.AST, lazy: bool) -> None:
        if isinstance(child, ast.Import | ast.ImportFrom):
            for target in _targets(child, module, is_package, known):
                found.append(Import(module, target, child.lineno, lazy))
            return
        inner = lazy or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda | ast.ClassDef)
        visit(child, inner)

    visit(tree, False)
    return found


def library_files(root: Path = ROOT) -> dict[str, Path]:
    files = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            files[module_name(path, root)] = path
    return files


def all_imports(root: Path = ROOT) -> list[Import]:
    files = library_files(root)
    known = set(files)
    return [imp for module, path in files.items() for imp in module_imports(path, module, known)]


def part_graph(imports: list[Import], own_parts: bool = True,
               modules: list[str] = ()) -> dict[str, dict[str, list[Import]]]:
    """part -> imported part -> the imports behind that edge (self-edges left out); `modules`' parts are nodes
    even when they import nothing of ours and nothing imports them."""
    graph: dict[str, dict[str, list[Import]]] = defaultdict(lambda: defaultdict(list))
    for module in modules:
        graph[part_of(module, own_parts)]
    for imp in imports:
        a, b = part_of(imp.source, own_parts), part_of(imp.target, own_parts)
        graph[a]  # every part is a node, importing or not
        graph[b]
        if a != b:
            graph[a][b].append(imp)
    return graph


def strongly_connected(graph: dict[str, dict[str, list[Import]]]) -> list[list[str]]:
    """Tarjan's components, each sorted; the list in no particular order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def connect(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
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
            out.append(sorted(comp))

    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))
    for v in sorted(graph):
        if v not in index:
            connect(v)
    return out


def module_cycles(imports: list[Import]) -> list[list[str]]:
    """Cycles between modules (not parts): components of the module graph with more than one module."""
    graph: dict[str, dict[str, list[Import]]] = defaultdict(lambda: defaultdict(list))
    for imp in imports:
        graph[imp.source]
        graph[imp.target]
        if imp.source != imp.target:
            graph[imp.source][imp.target].append(imp)
    return sorted(c for c in strongly_connected(graph) if len(c) > 1)


def layer_numbers(graph: dict[str, dict[str, list[Import]]]) -> dict[str, int]:
    """Each part's layer: 1 + the longest chain of imports below it, in the graph with cycles condensed (the
    parts of one cycle share a layer). The number of layers is the largest value."""
    comps = strongly_connected(graph)
    comp_of = {v: i for i, comp in enumerate(comps) for v in comp}
    below: dict[int, set[int]] = defaultdict(set)
    for a, targets in graph.items():
        for b in targets:
            if comp_of[a] != comp_of[b]:
                below[comp_of[a]].add(comp_of[b])
    depth: dict[int, int] = {}

    def level(c: int) -> int:
        if c not in depth:
            depth[c] = 1 + max((level(d) for d in below[c]), default=0)
        return depth[c]

    return {v: level(comp_of[v]) for v in graph}


def rank(part: str) -> int | None:
    """The index in LAYERS (bottom 0) of the layer holding `part`, or None when no layer names it."""
    for i, (_, parts, _) in enumerate(LAYERS):
        if part in parts:
            return i
    return None


def upward_imports(imports: list[Import], own_parts: bool = True) -> list[Import]:
    """Imports from a part into a part of a higher layer of LAYERS (parts no layer names count as the top)."""
    out = []
    for imp in imports:
        a, b = part_of(imp.source, own_parts), part_of(imp.target, own_parts)
        ra, rb = rank(a), rank(b)
        if a != b and ra is not None and (rb is None or rb > ra):
            out.append(imp)
    return out


def figures(root: Path = ROOT, own_parts: bool = True) -> dict:
    """The numbers the issue asks for, of the checkout at `root`."""
    imports = all_imports(root)
    graph = part_graph(imports, own_parts, list(library_files(root)))
    levels = layer_numbers(graph)
    cycles = [c for c in strongly_connected(graph) if len(c) > 1]
    return {
        "parts": len(graph),
        "edges": sum(len(t) for t in graph.values()),
        "levels": max(levels.values()),
        "part_cycles": cycles,
        "parts_in_cycles": sum(len(c) for c in cycles),
        "module_cycles": module_cycles(imports),
        "upward": upward_imports(imports, own_parts),
        "unplaced": sorted(p for p in graph if rank(p) is None),
        "imports": len(imports),
        "lazy": [imp for imp in imports if imp.lazy],
        "graph": graph,
        "level_of": levels,
    }


def report(root: Path = ROOT, edges: bool = False, own_parts: bool = True) -> str:
    f = figures(root, own_parts)
    graph, levels = f["graph"], f["level_of"]
    lines = [f"{root}: parts {'with' if own_parts else 'by package, without'} OWN_PARTS",
             f"{f['parts']} parts, {f['edges']} edges, {f['levels']} levels (longest chain of imports, a cycle "
             f"counted as one part), {len(f['part_cycles'])} cycle(s) of parts holding {f['parts_in_cycles']} "
             f"parts, {len(f['module_cycles'])} cycle(s) of modules, {len(f['upward'])} upward import(s) against "
             f"LAYERS, {len(f['unplaced'])} part(s) in no layer",
             f"{f['imports']} imports of our own modules: {f['imports'] - len(f['lazy'])} at module level, "
             f"{len(f['lazy'])} inside functions", ""]
    for level in range(1, f["levels"] + 1):
        lines.append(f"level {level:2d}: " + ", ".join(sorted(p for p, n in levels.items() if n == level)))
    for title, groups in (("cycles of parts", f["part_cycles"]), ("cycles of modules", f["module_cycles"])):
        lines += ["", f"{title}:"] + [f"  {' <-> '.join(c)}" for c in groups] + ([] if groups else ["  none"])
    lines += ["", "upward imports:"] + [f"  {i.source}:{i.line} -> {i.target}" + (" (lazy)" if i.lazy else "")
                                        for i in f["upward"]] + ([] if f["upward"] else ["  none"])
    if f["unplaced"]:
        lines += ["", "parts in no layer: " + ", ".join(f["unplaced"])]
    lines += ["", "edges (imports inside functions / all imports behind the edge):"]
    for a in sorted(graph):
        for b in sorted(graph[a]):
            behind = graph[a][b]
            lines.append(f"  {a} -> {b}  ({sum(i.lazy for i in behind)}/{len(behind)})")
            if edges:
                lines += [f"      {i.source}:{i.line} {i.target}" + (" (lazy)" if i.lazy else "") for i in behind]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=ROOT, help="checkout to read (default: this one)")
    parser.add_argument("--edges", action="store_true", help="list every import behind each edge")
    parser.add_argument("--packages", action="store_true", help="parts by package alone (OWN_PARTS not split)")
    args = parser.parse_args(argv)
    try:
        print(report(args.root.resolve(), args.edges, own_parts=not args.packages))
    except BrokenPipeError:  # piped into `head`
        sys.stderr.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
