"""The judge node's wire format: a JudgeRequest captured from a real in-process trial survives the batch
(note, scene context, drawer geometry, matched demo, images, seed-0 state and clip), and the judge node's
verdict equals the in-process judge's, field for field (the bus-trial test then checks whole logs)."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

from tests.planner_notes import tiny_note
from vptwin_rt.errors import SchemaError
from vptwin_rt.planner.backend import OfflineBackend, Verdict, verdict_from_message, verdict_message
from vptwin_rt.planner.trial import run_trials
from vptwin_rt.predictor.interface import load_predictor
from vptwin_rt.runtime import services, wire
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import objects as O
from vptwin_rt.world import rig


class Capturing(OfflineBackend):
    def __init__(self) -> None:
        super().__init__({arm: ikm.ArmKinematics(arm) for arm in rig.ARMS})
        self.requests: list = []

    def judge(self, request):
        self.requests.append(request)
        return super().judge(request)


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    """JudgeRequests of one staged VPTwin trial (stills, a matched demo) and one sim-only trial (no stills)."""
    out = tmp_path_factory.mktemp("judge")
    staged, baseline = Capturing(), Capturing()
    note = tiny_note(placement="left", arm="left")
    run_trials("grasp_cup", 1, out / "vptwin", load_predictor("sim-seed0"), seeds=2, size=32, placement="left",
               progress=False, note=note, backend=staged)
    run_trials("grasp_cup", 1, out / "sim-only", None, "sim-only", seeds=1, size=32, placement="left",
               progress=False, backend=baseline)
    assert staged.requests and staged.requests[0].stills is not None and staged.requests[0].demo is not None
    assert baseline.requests and baseline.requests[0].stills is None
    return staged.requests + baseline.requests


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def test_a_judge_request_survives_the_wire(captured):
    drawer = O.Drawer(pos=(0.0123456789, -0.2), lid_well=0.0031)  # a drawer scene's geometry, every field back
    for request in [*captured, replace(captured[0], drawer=drawer)]:
        trial_id, back = services.read_judge_request(services.judge_request("trial-1", request))
        assert trial_id == "trial-1"
        for f in ("note", "index", "round", "task", "demo", "drawer"):
            assert getattr(back, f) == getattr(request, f), f
        assert all(_same(getattr(back.ctx, f.name), getattr(request.ctx, f.name)) for f in fields(request.ctx))
        assert np.array_equal(back.image, request.image) and np.array_equal(back.i0, request.i0)
        assert (back.stills is None) == (request.stills is None)
        if request.stills is not None:
            assert np.array_equal(np.stack(back.stills), np.stack(request.stills))
        roll, got = request.rollout, back.rollout
        assert got.seed_ids == roll.seed_ids[:1] and got.names == list(roll.names)
        for name in ("pos", "quat", "end_q"):
            assert np.array_equal(getattr(got, name), getattr(roll, name)), name
        assert all(np.array_equal(got.tcp[a], roll.tcp[a]) for a in rig.ARMS)
        clips = np.asarray(roll.clips)
        if clips.ndim == 5 and clips.shape[1]:
            assert np.array_equal(got.clips[0], clips[0])  # the seed-0 clip a VLM judge looks at


def test_the_judge_node_gives_the_in_process_verdict(captured):
    backend = OfflineBackend({arm: ikm.ArmKinematics(arm) for arm in rig.ARMS})
    verdicts = []
    for request in captured:
        expected = backend.judge(request)
        got, calls = services.read_verdict(services.serve_judge(backend, services.judge_request("t", request)))
        assert got == expected and calls == []
        verdicts.append(expected)
    assert any(v.b_vp is None for v in verdicts) and any(v.b_vp is not None for v in verdicts)
    verdicts.append(Verdict(False, True, "short_of_object", "2 cm short", 0.25, [0.01, -0.02, 0.0]))
    for v in verdicts:  # and the logged verdict message reads back as the same verdict
        assert verdict_from_message(verdict_message(v, "t", 0, 0, 0, "offline")) == v


def test_a_damaged_judge_request_is_one_schema_error(captured):
    data = services.judge_request("t", captured[0])
    items = wire.decode_batch(data)
    with pytest.raises(SchemaError, match="expected the current image and I0"):
        services.read_judge_request(wire.encode([items[0], *items[2:]]))
    items[0][1].context = '{"note": null}'
    with pytest.raises(SchemaError, match="judge request: bad context"):
        services.read_judge_request(wire.encode(items))
