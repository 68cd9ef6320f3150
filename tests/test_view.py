"""`vptwin view` writes a Rerun recording whose entities hold every frame and action of the log; the live
blueprint follows the topics seen; several episodes never share an entity tree."""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from schemas import messages as m
from schemas import topics
from tests.conftest import run_cli, synthetic_frame, write_episode
from vptwin_rt.view.rerun_view import LiveView, blueprint


def _rows(path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def _view_objects(node) -> list:
    if isinstance(node, rrb.Blueprint):
        return _view_objects(node.root_container)
    if hasattr(node, "origin"):
        return [node]
    return [v for child in node.contents for v in _view_objects(child)]


def _views(node) -> list[tuple[str, str]]:
    """(view class, origin) of every view under a blueprint or container."""
    return [(type(v).__name__, v.origin) for v in _view_objects(node)]


def test_view_saves_rrd_with_all_channels(tmp_path):
    log = write_episode(tmp_path / "ep.mcap", n=12, seeds=2)
    out = tmp_path / "ep.rrd"
    result = run_cli("view", log, "--save", out)
    assert result.returncode == 0, result.stderr
    rows = _rows(out)
    # the same entity paths as Rerun's own MCAP import (the last test) gives the channels
    for entity in ("/camera/third_view/image", "/sim/seed/0/image", "/sim/seed/1/image", "/robot/action",
                   "/robot/joint_state"):
        assert rows.get(entity, 0) >= 12, (entity, rows)
    assert "/episode/meta" in rows


def test_several_episodes_get_their_own_subtrees(tmp_path):
    a = write_episode(tmp_path / "ep_a.mcap", n=5, seeds=1)
    b = write_episode(tmp_path / "ep_b.mcap", n=7)
    out = tmp_path / "two.rrd"
    result = run_cli("view", a, b, "--save", out)
    assert result.returncode == 0, result.stderr
    rows = _rows(out)
    assert rows.get("/ep_a/camera/third_view/image", 0) >= 5 and rows.get("/ep_b/camera/third_view/image", 0) >= 7
    assert rows.get("/ep_a/sim/seed/0/image", 0) >= 5 and "/ep_b/sim/seed/0/image" not in rows
    assert "/camera/third_view/image" not in rows  # nothing of either episode lands in a shared tree


def test_live_blueprint_shows_seeds_and_predictions_from_the_topics_seen():
    seen = {topics.CAMERA.name, topics.ACTION.name, topics.JOINT_STATE.name, topics.VERDICT.name,
            *(topics.seed_camera(k).name for k in range(10)), topics.seed_rollout(0).name,
            topics.prediction_camera("vptwin").name, topics.prediction_info("vptwin").name}
    views = _views(blueprint({"": seen}))
    origins = {origin for _, origin in views}
    assert {topics.seed_camera(k).name for k in range(10)} <= origins
    assert topics.prediction_camera("vptwin").name in origins
    assert ("TimeSeriesView", topics.ACTION.name) in views and ("TimeSeriesView", topics.JOINT_STATE.name) in views
    assert ("TextLogView", topics.VERDICT.name) in views
    assert topics.seed_rollout(0).name not in origins  # records without pixels get no image view


def test_live_view_adds_views_as_streams_arrive():
    rec = rr.RecordingStream("vptwin-test")
    rec.memory_recording()
    sent: list[rrb.Blueprint] = []
    live = LiveView(rec, send_blueprint=sent.append)
    frame = synthetic_frame(0, 8)
    image = m.RawImage(width=8, height=8, encoding="rgb8", step=24, data=frame.tobytes())
    live.on_sample(topics.CAMERA.name, 1, image)
    assert len(sent) == 1  # the real camera's view is there from the start
    live.on_sample(topics.seed_camera(3).name, 1, image)
    live.on_sample(topics.prediction_camera("p1").name, 1, image)
    live.on_sample(topics.seed_camera(3).name, 2, image)  # a known stream adds nothing
    assert len(sent) == 3
    assert topics.prediction_camera("p1").name in {o for _, o in _views(sent[-1])}
    assert topics.seed_camera(3).name in {o for _, o in _views(sent[-1])}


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


def _column(path, entity: str, name: str) -> list:
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path == entity and name in (batch := chunk.to_record_batch()).schema.names:
            return batch.column(name).to_pylist()
    return []


def test_predictions_are_shown_beside_their_ground_truth_with_psnr(tmp_path):
    import shutil

    import numpy as np

    from evaluator.metrics.pixel import psnr
    from replay.log import open_log
    from replay.runner import ReplayConfig, replay_logs

    ep = write_episode(tmp_path / "src" / "ep.mcap", n=12)
    [result] = replay_logs(ReplayConfig(logs=(ep,), predictor="copy-last", name="copy", out=tmp_path / "pred"),
                           progress=False)
    with open_log(ep) as log:
        real = log.frames()[1]
    moved = tmp_path / "moved"
    moved.mkdir()
    shutil.move(ep, moved / "ep.mcap")
    out = tmp_path / "pred.rrd"
    lost = run_cli("view", tmp_path / "pred", "--save", out)
    assert lost.returncode == 1 and lost.stderr.count("\n") == 1 and "--sources DIR" in lost.stderr, lost.stderr

    found = run_cli("view", tmp_path / "pred", "--save", out, "--sources", moved)
    assert found.returncode == 0, found.stderr
    rows = _rows(out)
    for entity in ("/camera/third_view/image", "/robot/action", "/robot/joint_state"):  # from the source episode
        assert rows.get(entity, 0) >= 12, (entity, rows)
    with open_log(result.out) as log:
        predicted = log.prediction_frames("copy")[1]
    psnr_entity = topics.prediction_camera("copy").name + "/psnr"
    # the predicted frames sit at their source frame indexes (1..11 after one context frame), not from 0
    assert _column(out, topics.prediction_camera("copy").name, "frame") == list(range(1, 12))
    assert _column(out, psnr_entity, "frame") == list(range(1, 12))
    values = np.array(_column(out, psnr_entity, "Scalars:scalars"), dtype=np.float64).reshape(-1)
    np.testing.assert_allclose(values, psnr(predicted, real[1:]))


def _containers(node) -> list:
    """Every container under a blueprint or container, depth first."""
    if isinstance(node, rrb.Blueprint):
        return _containers(node.root_container)
    if hasattr(node, "origin"):
        return []
    return [node] + [c for child in node.contents for c in _containers(child)]


def test_a_bench_episode_reads_at_a_glance():
    """The bench's recording of one test episode: the four main models beside the ground truth in one grid, the
    training seeds and ablations in a tab of their own, one PSNR plot holding every stream's series, and no panel
    for a channel the recording does not have (catches one ground-truth / prediction pair and one PSNR sliver per
    stream, an empty joint-state plot beside prediction logs, an empty verdict panel)."""
    from vptwin_rt.view.rerun_view import psnr_entity

    streams = ["vptwin", "iws", "copy-last", "sim-seed0", "vptwin-s1", "iws-s1", "vptwin-k0", "vptwin-fail-k1"]
    names = {topics.CAMERA.name, topics.ACTION.name, *(topics.prediction_camera(p).name for p in streams),
             *(psnr_entity(p) for p in streams), *(topics.prediction_info(p).name for p in streams)}
    bp = blueprint({"": names})
    grids = {c.name: [v.origin for v in c.contents] for c in _containers(bp) if isinstance(c, rrb.Grid)}
    camera = topics.CAMERA.name
    assert grids["main models"] == [camera] + [topics.prediction_camera(p).name
                                               for p in ("vptwin", "iws", "copy-last", "sim-seed0")]
    assert grids["training seeds and ablations"] == [camera] + [
        topics.prediction_camera(p).name for p in sorted(["vptwin-s1", "iws-s1", "vptwin-k0", "vptwin-fail-k1"])]
    assert any(isinstance(c, rrb.Tabs) for c in _containers(bp))
    plots = [v for c in _containers(bp) for v in c.contents if isinstance(v, rrb.TimeSeriesView)]
    psnr_plots = [v for v in plots if v.origin != topics.ACTION.name]
    assert len(psnr_plots) == 1 and sorted(psnr_plots[0].contents) == sorted(f"+ {psnr_entity(p)}" for p in streams)
    origins = {origin for _, origin in _views(bp)}
    assert topics.JOINT_STATE.name not in origins and topics.VERDICT.name not in origins  # not in this recording
    ids = [v.id for v in _view_objects(bp)]
    assert len(ids) == len(set(ids))  # a view placed in two tabs shows in one; the other is an empty panel


def test_streams_that_are_not_the_benchs_share_one_grid_and_episodes_keep_their_prefix():
    from vptwin_rt.view.rerun_view import psnr_entity

    prefix = "/ep_a"
    names = {topics.CAMERA.name, topics.prediction_camera("b").name, topics.prediction_camera("a").name,
             psnr_entity("a")}
    bp = blueprint({prefix: names, "/ep_b": {topics.CAMERA.name}})
    grids = [c for c in _containers(bp) if isinstance(c, rrb.Grid)]
    assert [[v.origin for v in g.contents] for g in grids] == [
        [prefix + topics.CAMERA.name, prefix + topics.prediction_camera("a").name,
         prefix + topics.prediction_camera("b").name]]
    [plot] = [v for c in _containers(bp) for v in c.contents if isinstance(v, rrb.TimeSeriesView)]
    assert plot.origin == prefix and plot.contents == [f"+ {prefix}{psnr_entity('a')}"]  # b has no PSNR series


def test_a_prediction_shown_with_a_source_without_joint_states_gets_no_joint_state_plot(tmp_path):
    """The bench replays rollout banks, which hold no joint states: the recording of their predictions must not
    offer an (empty) joint-state plot, and still the source's camera and actions (catches the source's channels
    assumed rather than read)."""
    import numpy as np

    from recorder import EpisodeWriter
    from replay.log import open_log
    from replay.runner import ReplayConfig, replay_logs
    from schemas.records import EpisodeMeta
    from tests.conftest import frame_time
    from vptwin_rt.view.rerun_view import _prediction_sources, recording_topics

    bank = tmp_path / "bank.mcap"
    with EpisodeWriter(bank, EpisodeMeta("bank", "grasp_cup", placement="centre", split="test")) as w:
        for i in range(6):
            w.add_frame(frame_time(i), synthetic_frame(i, 16))
            w.add_action(frame_time(i), np.full(14, i * 0.01))
    [result] = replay_logs(ReplayConfig(logs=(bank,), predictor="copy-last", name="copy", out=tmp_path / "pred"),
                           progress=False)
    with open_log(result.out) as log:
        found = _prediction_sources([log], [])
        [names] = recording_topics([log], [""], found).values()
    assert found == {result.out: bank}
    assert topics.CAMERA.name in names and topics.ACTION.name in names and topics.JOINT_STATE.name not in names
    assert topics.JOINT_STATE.name not in {origin for _, origin in _views(blueprint({"": names}))}
