"""The layering rules (issue 38, part 2; docs/layers.md): the project's own imports, read with `ast` at the top of
modules and inside functions alike, never point up a layer and never make a cycle, of parts or of modules.

The allowed order is data: `LAYERS` and `OWN_PARTS` in scripts/import_layers.py, which also prints the graph
(`.venv/bin/python scripts/import_layers.py`)."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _load_layers():
    spec = importlib.util.spec_from_file_location("import_layers", REPO / "scripts" / "import_layers.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


L = _load_layers()


@pytest.fixture(scope="module")
def imports():
    return L.all_imports(REPO)


def _where(found) -> str:
    return "\n".join(f"  {i.source}:{i.line} imports {i.target}" + (" (inside a function)" if i.lazy else "")
                     for i in found)


def test_every_part_sits_in_one_layer(imports):
    placed = [p for _, parts, _ in L.LAYERS for p in parts]
    assert len(placed) == len(set(placed)), "a part is named in two layers"
    graph = L.part_graph(imports, modules=list(L.library_files(REPO)))
    assert sorted(p for p in graph if L.rank(p) is None) == [], "parts no layer names: add them to LAYERS"
    assert sorted(set(placed) - set(graph)) == [], "LAYERS names parts that do not exist"


def test_no_import_points_up_a_layer(imports):
    upward = L.upward_imports(imports)
    assert not upward, "imports pointing up a layer (see LAYERS in scripts/import_layers.py):\n" + _where(upward)


def test_no_cycle_of_parts(imports):
    graph = L.part_graph(imports)
    cycles = [c for c in L.strongly_connected(graph) if len(c) > 1]
    detail = "\n".join(f"  {' <-> '.join(c)}: " + "; ".join(
        f"{i.source}:{i.line} -> {i.target}" for a in c for b in graph[a] if b in c for i in graph[a][b][:2])
        for c in cycles)
    assert not cycles, f"parts that import each other:\n{detail}"


def test_no_cycle_of_modules(imports):
    cycles = L.module_cycles(imports)
    assert not cycles, "modules that import each other:\n" + "\n".join(f"  {' <-> '.join(c)}" for c in cycles)


def test_the_log_layer_imports_nothing_above_it(imports):
    """The bottom (schemas) imports nothing of ours outside itself; the codec has one home."""
    out = [i for i in imports if i.source.split(".")[0] == "schemas" and i.target.split(".")[0] != "schemas"]
    assert not out, _where(out)
    defined = {}
    for path in L.library_files(REPO).values():
        for name in re.findall(r"^def (\w*varint\w*|encode_joint_states|image_array|joint_vector|decode_batch)\(",
                               path.read_text(), re.M):
            defined.setdefault(name, []).append(str(path.relative_to(REPO)))
    assert all(where == ["schemas/codec.py"] for where in defined.values()), defined


def test_lazy_imports_of_ours_say_why(imports):
    """An import of our own modules inside a function keeps a heavy library off a light path, and says so."""
    files = L.library_files(REPO)
    silent = []
    for imp in imports:
        if not imp.lazy:
            continue
        line = files[imp.source].read_text().splitlines()[imp.line - 1]
        if "# lazy:" not in line:
            silent.append(imp)
    assert not silent, "imports inside functions without a `# lazy: <why>` comment:\n" + _where(silent)


def test_the_rules_catch_an_upward_import_and_a_cycle(tmp_path):
    """The checks themselves: a copy of schemas/ importing recorder fails both rules."""
    for package in L.PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "schemas" / "topics.py").write_text("def f():\n    from recorder import writer\n")
    (tmp_path / "recorder" / "writer.py").write_text("from schemas import topics\n")
    found = L.all_imports(tmp_path)
    assert [(i.source, i.target, i.lazy) for i in L.upward_imports(found)] == [("schemas.topics", "recorder.writer",
                                                                               True)]
    assert L.module_cycles(found) == [["recorder.writer", "schemas.topics"]]
    assert [c for c in L.strongly_connected(L.part_graph(found)) if len(c) > 1] == [["recorder", "schemas"]]


def test_docs_draw_the_layers():
    """docs/layers.md names every layer and every part, in LAYERS' order."""
    text = (REPO / "docs" / "layers.md").read_text()
    positions = [text.find(f"**{name}**") for name, _, _ in L.LAYERS]
    assert -1 not in positions, [name for (name, _, _), p in zip(L.LAYERS, positions) if p == -1]
    assert positions == sorted(positions, reverse=True), "docs/layers.md draws the layers top first"
    missing = [p for _, parts, _ in L.LAYERS for p in parts if f"`{p}`" not in text]
    assert not missing, f"docs/layers.md does not name {missing}"
    assert all(f"`{m}`" in text for m in L.OWN_PARTS)
