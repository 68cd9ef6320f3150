"""`vptwin view` writes a Rerun recording whose entities hold every frame and action of the log."""

from __future__ import annotations

from rerun.chunk import RrdReader

from tests.conftest import run_cli, write_episode


def test_view_saves_rrd_with_all_channels(tmp_path):
    log = write_episode(tmp_path / "ep.mcap", n=12, seeds=2)
    out = tmp_path / "ep.rrd"
    result = run_cli("view", log, "--save", out)
    assert result.returncode == 0, result.stderr
    rows: dict[str, int] = {}
    for chunk in RrdReader(out).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    for entity in ("/real/camera", "/sim/seed_0", "/sim/seed_1", "/action", "/joint_state"):
        assert rows.get(entity, 0) >= 12, (entity, rows)
    assert "/episode" in rows


def test_view_needs_a_destination(tmp_path):
    log = write_episode(tmp_path / "ep.mcap", n=3)
    result = run_cli("view", log)
    assert result.returncode == 1 and "--save FILE.rrd" in result.stderr


def test_rerun_mcap_importer_opens_our_logs_without_our_code(tmp_path):
    """Rerun's native MCAP import (what `rerun file.mcap` uses) decodes every channel from the embedded schemas."""
    from rerun.chunk import McapReader

    log = write_episode(tmp_path / "ep.mcap", n=7, seeds=1)
    rows: dict[str, int] = {}
    components: dict[str, set[str]] = {}
    for chunk in McapReader(str(log)).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        components.setdefault(chunk.entity_path, set()).update(chunk.to_record_batch().schema.names)
    assert rows["/camera/third_view/image"] >= 7 and rows["/sim/seed/0/image"] >= 7
    assert any("Image" in c for c in components["/camera/third_view/image"]), components["/camera/third_view/image"]
    assert rows["/robot/action"] >= 7
