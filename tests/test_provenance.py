"""The code version: a hash of the source that runs and of the libraries that compute results, not the commit."""

from __future__ import annotations

from vptwin_rt import provenance


def _trees(root):
    (root / "pkg" / "sub").mkdir(parents=True)
    (root / "pkg" / "a.py").write_text("x = 1\n")
    (root / "pkg" / "sub" / "data.json").write_text("{}")
    return [root / "pkg"]


def test_the_source_hash_follows_the_package_files_and_nothing_beside_them(tmp_path):
    """Catches a version that moves when a result or a page is committed (the old HEAD-commit version did),
    and one that misses a changed module, a renamed file or package data."""
    trees = _trees(tmp_path)
    before = provenance.tree_hash(trees)
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "report.md").write_text("a new shard")
    (tmp_path / "pkg" / "__pycache__").mkdir()
    (tmp_path / "pkg" / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0")
    assert provenance.tree_hash(trees) == before
    (tmp_path / "pkg" / "sub" / "data.json").write_text('{"k": 1}')
    changed = provenance.tree_hash(trees)
    assert changed != before
    (tmp_path / "pkg" / "sub" / "data.json").rename(tmp_path / "pkg" / "sub" / "other.json")
    assert provenance.tree_hash(trees) not in (before, changed)


def test_the_code_version_covers_the_computing_libraries(monkeypatch):
    provenance.code_version.cache_clear()
    try:
        first = provenance.code_version()
        assert first.startswith("0.1.0+src.") and len(first.split(".")[-1]) == 12
        real = provenance.library_versions
        monkeypatch.setattr(provenance, "library_versions", lambda names=provenance.COMPUTING_LIBRARIES:
                            {**real(names), "mujoco": "9.9.9"})
        provenance.code_version.cache_clear()
        assert provenance.code_version() != first
    finally:
        monkeypatch.undo()
        provenance.code_version.cache_clear()


def test_the_import_closure_holds_every_module_the_code_really_loads():
    """The static closure a shard hashes as "what produces or scores it", against what Python really imports
    for the same modules in a fresh process (an independent reference): a missed relative import, `__init__.py`
    or `from a import module` would leave files out, and a change there unflagged."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    modules = ["vptwin_rt.verbs.record", "vptwin_rt.verbs.evaluate", "evaluator.report"]
    root = Path(provenance.__file__).resolve().parent.parent
    probe = ("import json, sys; from pathlib import Path; import importlib\n"
             f"for m in {modules!r}: importlib.import_module(m)\n"
             f"root = Path({str(root)!r})\n"
             "files = [Path(m.__file__).resolve() for m in list(sys.modules.values())\n"
             "         if getattr(m, '__file__', None)]\n"
             "print(json.dumps(sorted(f.relative_to(root).as_posix() for f in files if f.is_relative_to(root))))")
    loaded = json.loads(subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                                       cwd=root).stdout)
    loaded = [f for f in loaded if f.split("/")[0] in provenance.PACKAGE_TREES]
    closure = set(provenance.import_closure(modules))
    assert loaded and set(loaded) <= closure, sorted(set(loaded) - closure)
    assert "vptwin_rt/verbs/up.py" not in closure  # named only in the CLI's verb list, never imported by these
