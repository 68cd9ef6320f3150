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
