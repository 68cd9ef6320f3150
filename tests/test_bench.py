"""`vptwin bench`: the content cache, the fail-context rule, the paper-style tables, and the micro scale end to
end (record -> rollouts -> failures -> train -> replay -> ablations -> eval -> report, then a second run that
does nothing and a changed episode that redoes only its own work)."""

from __future__ import annotations

import json
import random
import re
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_cli

# -- the cache, on a pipeline of plain file-writing steps (no verbs: fast) ------------------------------------


def _toy_bench(tmp_path: Path, calls: list[list[str]]):
    """A bench whose steps copy files: `split` per episode (item step), then `merge` over all outputs."""
    from vptwin_rt.bench.executor import Step
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench

    src, out = tmp_path / "src", tmp_path / "out"

    def call(argv: list[str]) -> int:
        calls.append(argv)
        if argv[0] == "split":
            for name in argv[1:]:
                (out / f"{name}.half").write_bytes((src / name).read_bytes()[::2])
        else:
            (out / "merged").write_bytes(b"".join(p.read_bytes() for p in sorted(out.glob("*.half"))))
        return 0

    class Toy(Bench):
        def steps(self):
            def items():
                return {p.name: ({"src": self.cache.sha256(p)}, lambda p=p: [out / f"{p.name}.half"])
                        for p in sorted(src.iterdir())}

            split = Step("split", "halve every episode", {"v": 1},
                         lambda ids: ["split", *(ids if ids is not None else sorted(items()))], items=items)
            merge = Step("merge", "merge the halves", {"v": 1}, lambda _: ["merge"],
                         inputs=lambda: {"split": self.keys["split"]}, outputs=lambda: [out / "merged"])
            return [split, merge]

    out.mkdir(exist_ok=True)
    return Toy(get_scale("micro"), out, call=call, echo=lambda line: None)


def test_cache_second_run_does_nothing_and_a_changed_input_redoes_only_its_item(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for i in range(3):
        (src / f"ep{i}").write_bytes(bytes(range(i, i + 40)))
    calls: list[list[str]] = []
    first = _toy_bench(tmp_path, calls).run()
    assert [r.status for r in first.steps] == ["ran", "ran"]
    assert calls == [["split", "ep0", "ep1", "ep2"], ["merge"]]
    outputs = sorted((tmp_path / "out").glob("*.half")) + [tmp_path / "out" / "merged"]
    mtimes = {p: p.stat().st_mtime_ns for p in outputs}

    calls.clear()
    second = _toy_bench(tmp_path, calls).run()  # a fresh process: only the stamps on disk say what is done
    assert [r.status for r in second.steps] == ["cached", "cached"]
    assert calls == []
    assert {p: p.stat().st_mtime_ns for p in outputs} == mtimes

    (src / "ep1").touch()  # a new mtime, the same bytes: nothing to redo
    assert [r.status for r in _toy_bench(tmp_path, calls).run().steps] == ["cached", "cached"]

    (src / "ep1").write_bytes(b"changed content")
    calls.clear()
    third = _toy_bench(tmp_path, calls).run()
    assert calls == [["split", "ep1"], ["merge"]]  # ep0 and ep2 are not redone; the step after them is
    assert third.steps[0].redone == 1 and third.steps[0].items == 3
    assert (tmp_path / "out" / "ep0.half").stat().st_mtime_ns == mtimes[tmp_path / "out" / "ep0.half"]

    (tmp_path / "out" / "ep2.half").write_bytes(b"damaged")  # an output that no longer hashes as stamped
    calls.clear()
    _toy_bench(tmp_path, calls).run()
    assert calls == [["split", "ep2"]]  # redone; its inputs did not change, so neither does the merge's key
    assert (tmp_path / "out" / "ep2.half").read_bytes() == bytes(range(2, 42))[::2]


def test_an_interrupted_per_episode_step_keeps_the_episodes_it_finished(tmp_path):
    from vptwin_rt.errors import VPTwinError

    src, out = tmp_path / "src", tmp_path / "out"
    src.mkdir()
    for i in range(4):
        (src / f"ep{i}").write_bytes(bytes(range(i, i + 40)))
    calls: list[list[str]] = []
    _toy_bench(tmp_path, calls).run()
    (src / "ep0").write_bytes(b"new content 0")  # ep0 and ep3 change; ep0's old half stays on disk
    (src / "ep3").write_bytes(b"new content 3")
    (src / "ep4").write_bytes(b"a new episode")
    bench = _toy_bench(tmp_path, calls)
    original = bench.call

    def cut_short(argv):  # makes the halves of its first two episodes, then the run dies
        calls.append(argv)
        if argv[0] == "split":
            for name in argv[1:3]:
                (out / f"{name}.half").write_bytes((src / name).read_bytes()[::2])
            return 1
        return original(argv)

    bench.call = cut_short
    calls.clear()
    with pytest.raises(VPTwinError):
        bench.run()
    assert calls == [["split", "ep0", "ep3", "ep4"]]
    calls.clear()
    again = _toy_bench(tmp_path, calls).run()
    assert calls == [["split", "ep4"], ["merge"]]  # ep0 and ep3 were finished by the run that died
    assert again.steps[0].redone == 1
    assert (out / "merged").read_bytes() == b"".join(
        (src / f"ep{i}").read_bytes()[::2] for i in range(5))
    calls.clear()
    assert [r.status for r in _toy_bench(tmp_path, calls).run().steps] == ["cached", "cached"] and calls == []

    # A half left from before the interrupted run, whose episode changed since, is not taken as made by it.
    (src / "ep1").write_bytes(b"changed after its half was made")
    bench = _toy_bench(tmp_path, calls)
    bench.call = lambda argv: 1  # dies before making anything
    with pytest.raises(VPTwinError):
        bench.run()
    calls.clear()
    _toy_bench(tmp_path, calls).run()
    assert calls == [["split", "ep1"], ["merge"]]


def test_an_interrupted_training_step_resumes_from_its_checkpoint_under_the_same_key_only(tmp_path):
    """A training step cut short (a kill, a failed command) is run again with --resume when its key is the one
    it was cut short under and its output folder holds a checkpoint to go on from; under a changed key, or
    with nothing to go on from, it starts afresh; a finished step leaves no pending record."""
    from vptwin_rt.bench.executor import Step
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench
    from vptwin_rt.errors import VPTwinError

    out, calls = tmp_path / "out", []
    out.mkdir()
    left = {"steps": 0}  # what the step's checkpoint folder holds to go on from

    def toy(version: int, call):
        class Toy(Bench):
            def steps(self):
                return [Step("train/x", "train x", {"v": version}, lambda _: ["train", "x"],
                             outputs=lambda: [out / "x.weights"], resumable=lambda: left["steps"])]
        return Toy(get_scale("micro"), out, call=call, echo=lambda line: None)

    def dies(argv):
        calls.append(argv)
        left["steps"] = 500  # it wrote a checkpoint before it died
        return 1

    def finishes(argv):
        calls.append(argv)
        (out / "x.weights").write_bytes(b"w")
        return 0

    with pytest.raises(VPTwinError):
        toy(1, dies).run()
    with pytest.raises(VPTwinError):
        toy(1, dies).run()
    toy(1, finishes).run()
    assert calls == [["train", "x"], ["train", "x", "--resume"], ["train", "x", "--resume"]]
    assert not list((out / ".bench").glob("*.pending.json"))
    calls.clear()
    assert [r.status for r in toy(1, finishes).run().steps] == ["cached"] and calls == []

    with pytest.raises(VPTwinError):
        toy(2, dies).run()  # a new key: afresh, even though a checkpoint is there
    left["steps"] = 0  # ... and nothing to go on from: afresh too
    toy(2, finishes).run()
    assert calls == [["train", "x"], ["train", "x"]]


# A child of the --jobs toy bench: `a` and `b` each wait for the other to have started (so run one after the
# other, both time out), `c` needs `a`'s output; FAIL names a step that prints a one-line error and exits 2.
_JOB = """
import os, sys, time, pathlib
me = sys.argv[1]
pathlib.Path(me + ".started").touch()
partner = {"a": "b", "b": "a"}.get(me)
deadline = time.monotonic() + 30
while partner and not pathlib.Path(partner + ".started").exists():
    if time.monotonic() > deadline:
        sys.exit(f"{me}: {partner} never started beside me")
    time.sleep(0.05)
if me == "c" and not pathlib.Path("a.out").exists():
    sys.exit("c: started before a finished")
if os.environ.get("FAIL") == me:
    print(f"vptwin train: {me}: a one-line error", flush=True)
    sys.exit(2)
time.sleep(0.5)
pathlib.Path(me + ".out").write_text(me)
"""


def _jobs_bench(out: Path, jobs: int, spawned: list[str]):
    import subprocess
    import sys

    from vptwin_rt.bench.executor import Step
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench

    def spawn(argv: list[str], log: Path):
        spawned.append(argv[0])
        with open(log, "wb") as f:
            return subprocess.Popen([sys.executable, "-c", _JOB, *argv], stdout=f, stderr=subprocess.STDOUT)

    class Toy(Bench):
        def steps(self):
            def step(name, needs=()):
                return Step(name, f"step {name}", {"v": 1}, lambda _: [name],
                            inputs=lambda: {n: self.keys[n] for n in needs},
                            outputs=lambda: [q for q in [out / f"{name}.out"] if q.is_file()], needs=needs,
                            concurrent=True)
            # c comes before b but needs a: the scheduler starts a and b, then c once a is done
            return [step("a"), step("c", ("a",)), step("b")]

    out.mkdir(exist_ok=True)
    return Toy(get_scale("micro"), out, jobs=jobs, spawn=spawn, echo=lambda line: None,
               call=lambda argv: pytest.fail(f"ran {argv} in process"))


def test_jobs_run_steps_side_by_side_after_what_they_need_and_stamp_them_as_a_plain_run(tmp_path):
    out, spawned = tmp_path / "out", []
    started = __import__("time").monotonic()
    result = _jobs_bench(out, 2, spawned).run()
    wall = __import__("time").monotonic() - started
    assert [r.status for r in result.steps] == ["ran", "ran", "ran"]  # reported in the steps' order
    assert spawned == ["a", "b", "c"]
    assert all((out / f"{n}.out").is_file() for n in "abc")
    shares = {r.id: r.share for r in result.steps}
    seconds = {r.id: r.seconds for r in result.steps}
    assert shares["a"] < seconds["a"] and shares["b"] < seconds["b"]  # they overlapped
    assert sum(shares.values()) <= wall + 0.5  # the shares add up to (at most) the time the block took
    # The stamps are the plain pipeline's: a run without --jobs finds every step done and runs nothing.
    again = _jobs_bench(out, 1, spawned).run()
    assert [r.status for r in again.steps] == ["cached"] * 3 and len(spawned) == 3


def test_a_job_with_nothing_beside_it_gets_every_core_and_side_by_side_jobs_share_them(tmp_path, monkeypatch):
    """Stage 1 runs alone (every stage 2 needs it): with --jobs 2 it took one thread of two before."""
    import subprocess
    import sys

    from vptwin_rt.bench.executor import Step
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench

    monkeypatch.setattr("os.cpu_count", lambda: 4)
    out, spawned = tmp_path / "out", {}
    out.mkdir()

    def spawn(argv: list[str], log: Path):
        spawned[argv[0]] = argv[argv.index("--threads") + 1]
        with open(log, "wb") as f:
            return subprocess.Popen([sys.executable, "-c", _JOB, *argv], stdout=f, stderr=subprocess.STDOUT)

    class Toy(Bench):
        def steps(self):
            def step(name, needs=()):
                return Step(name, f"step {name}", {"v": 1}, lambda _: [name, "--threads", "9"],
                            inputs=lambda: {n: self.keys[n] for n in needs},
                            outputs=lambda: [q for q in [out / f"{name}.out"] if q.is_file()], needs=needs,
                            concurrent=True)
            return [step("s"), step("t", ("s",)), step("u", ("s",))]

    result = Toy(get_scale("micro"), out, jobs=2, spawn=spawn, echo=lambda line: None,
                 call=lambda argv: pytest.fail(f"ran {argv} in process")).run()
    assert spawned == {"s": "4", "t": "2", "u": "2"}
    assert [r.command for r in result.steps] == [f"vptwin {n} --threads {k}" for n, k in spawned.items()]


def test_a_failing_job_lets_the_running_one_finish_then_fails_with_its_error_line(tmp_path, monkeypatch):
    from vptwin_rt.errors import VPTwinError

    monkeypatch.setenv("FAIL", "b")
    out, spawned = tmp_path / "out", []
    with pytest.raises(VPTwinError) as failed:
        _jobs_bench(out, 2, spawned).run()
    message = str(failed.value)
    assert "(`vptwin b`) failed with exit code 2: vptwin train: b: a one-line error" in message
    assert "(its output: .bench/logs/b.log)" in message
    assert (out / "a.out").is_file() and (out / ".bench" / "a.json").is_file()  # a's work is kept and stamped
    assert "c" not in spawned and not (out / ".bench" / "b.json").exists()
    monkeypatch.delenv("FAIL")
    rerun = _jobs_bench(out, 2, spawned).run()
    assert {r.id: r.status for r in rerun.steps} == {"a": "cached", "c": "ran", "b": "ran"}


def test_a_stamp_is_written_atomically_and_a_damaged_one_means_not_done(tmp_path):
    from vptwin_rt.bench.cache import Cache, Stamp

    cache = Cache(tmp_path)
    (tmp_path / "a").write_text("x")
    cache.write(Stamp("s/1", "k", cache.hashes([tmp_path / "a"]), {}, 1.5, "vptwin x"))
    assert cache.done("s/1", "k") is not None
    assert cache.done("s/1", "other key") is None
    assert not list(cache.dir.glob("*.partial"))
    cache.stamp_path("s/1").write_text("{ not json")
    assert cache.done("s/1", "k") is None


def test_replay_keys_use_the_shared_content_key(tmp_path, episode):
    """The bench's stamps and replay's PredictionInfo are keyed by the one helper (same bytes as before)."""
    import hashlib
    import json

    from replay.runner import ReplayConfig, Replayer
    from vptwin_rt.files import content_key

    replayer = Replayer(ReplayConfig(logs=(), predictor="copy-last", name="c", out=tmp_path))
    parts = {"model_id": replayer.predictor.model_id, "checkpoint_hash": replayer.predictor.checkpoint_hash,
             "spec": "copy-last", "context_k": None, "start": "first", "seed": 0, "context_frames": 1,
             "context_seeds": None, "options": {}, "source_sha256": "abc"}
    assert replayer.replay_key("abc") == content_key(parts)
    assert content_key(parts) == hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


# -- the fail-context rule (Appendix, fail-dest ablation) -------------------------------------------------------


def _appendix_rule(failed: set[int], k: int, slots: int = 10) -> list[int]:
    """'Concat receives the k lowest-index failed dests, cycled into all 10 slots', written out directly."""
    lowest = []
    for seed in range(100):
        if seed in failed and len(lowest) < k:
            lowest.append(seed)
    return [lowest[j % k] for j in range(slots)]


def test_fail_context_is_the_k_lowest_index_failed_rollouts_cycled_for_every_eval_seed():
    from vptwin_rt.predictor.context import choose_context, cycle_slots

    rng = random.Random(7)
    for _ in range(200):
        failed = set(rng.sample(range(10), rng.randint(1, 6)))
        order = list(range(10))
        for k in range(1, len(failed) + 1):
            for eval_seed in (0, 1, 2):
                chosen = choose_context(order, k, eval_seed, sorted(failed, key=lambda _: rng.random()))
                assert cycle_slots(chosen, 10) == _appendix_rule(failed, k), (failed, k, eval_seed)


class SeedEcho:
    """A plugin that records the rollout seeds each request carried."""

    model_id, checkpoint_hash, uses_seeds = "seed-echo", "", True
    seen: list[list[int]] = []

    def predict(self, request):
        SeedEcho.seen.append(list(request.seed_ids))
        return np.repeat(request.context_frames[-1:], request.n_frames - request.n_context, axis=0)


def make_seed_echo(**_options):
    return SeedEcho()


def test_replay_context_seeds_failed_reads_each_bank_and_skips_banks_with_too_few(tmp_path):
    from recorder import EpisodeWriter
    from replay import open_log
    from replay.runner import FAILED_POOL, ReplayConfig, replay_logs
    from schemas.records import EpisodeMeta, SeedParams
    from tests.conftest import frame_time, synthetic_frame
    from vptwin_rt.twin.bank import FAILED_SEEDS_KEY

    logs = tmp_path / "logs"
    logs.mkdir()
    for name, failed in (("a", "7,2,5"), ("b", "4")):  # a bank (seeds 0-9) with its failed seeds recorded
        meta = EpisodeMeta(name, "grasp_cup", split="test", outcome="success",
                           provenance={FAILED_SEEDS_KEY: failed})
        with EpisodeWriter(logs / f"{name}.mcap", meta) as w:
            for i in range(6):
                w.add_frame(frame_time(i), synthetic_frame(i))
                w.add_action(frame_time(i), np.full(14, i * 0.01))
                for k in range(10):
                    w.add_seed_frame(k, frame_time(i), synthetic_frame(i, seed=k + 1),
                                     SeedParams(k, setting="measured-catalog") if i == 0 else None)
    SeedEcho.seen.clear()
    config = ReplayConfig(logs=(logs,), predictor="tests.test_bench:make_seed_echo", name="fail", out=tmp_path / "pred",
                          context_k=2, context_seeds=FAILED_POOL, context_label="fail")
    results = {r.source.name: r for r in replay_logs(config, progress=False)}
    assert results["a.mcap"].status == "written"
    assert results["b.mcap"].status == "excluded" and "1 failed rollout" in results["b.mcap"].reason
    assert SeedEcho.seen == [[2, 5]]  # the two lowest-index failed seeds of a, not 7
    with open_log(results["a.mcap"].out) as pred:
        assert dict(pred.prediction_info("fail").options)["context_seeds"] == "2,5"
    assert run_cli("replay", logs, "--predictor", "copy-last", "--name", "x", "--out", tmp_path / "p2",
                   "--context-seeds", "2,x").returncode == 1


# -- the tables, from a hand-made metric database -----------------------------------------------------------------


def _pred_row(D, name, model, model_id, family, episode, *, setting="measured-catalog", k=10, label="",
              start="first", seed=0, outcome="success", uses_seeds=True, train_seed=None):
    row = {c: None for c in D.PREDICTION_COLUMNS}
    row["train_seed"] = train_seed if train_seed is not None else (0 if model in ("vptwin", "iws") else None)
    row.update(pred_path=f"/p/{setting}/{episode}.pred-{name}.mcap", name=name, model=model, model_id=model_id,
               family=family, setting=setting, split="test", outcome=outcome, start_mode=start, context_k=k,
               context_label=label, eval_seed=seed, uses_seeds=uses_seeds, episode_id=episode,
               lpips_status="skipped", lpips_reason="no weights")
    return row


def _metric_db(tmp_path: Path, second_seed: bool = False) -> Path:
    from evaluator import schema as D
    from evaluator.sql import connect

    # Family PSNR (full horizon), per model: vptwin grasp 30 (2 episodes: 29, 31), drawer 26 (3 episodes);
    # iws grasp 25, drawer 23. k ablation of vptwin on grasp: k=0 (seed 0): 20; k=1 seeds 0..2: 27, 28, 29.
    episodes = {"grasp_cup": ["g1", "g2"], "open_close_drawer": ["d1", "d2", "d3"]}
    psnr = {("vptwin", "grasp_cup"): [29.0, 31.0], ("vptwin", "open_close_drawer"): [25.0, 26.0, 27.0],
            ("iws", "grasp_cup"): [25.0, 25.0], ("iws", "open_close_drawer"): [23.0, 23.0, 23.0]}
    ids = {"vptwin": "vptwin-core-tiny", "iws": "iws-action-only-tiny"}
    preds, rows = [], []

    def add(pred, value, ssim=0.8):
        preds.append(pred)
        for horizon in ("full", "prefix30"):
            row = {c: None for c in D.EPISODE_COLUMNS}
            row.update(pred_path=pred["pred_path"], name=pred["name"], horizon=horizon, episode_id=pred["episode_id"],
                       family=pred["family"], setting=pred["setting"], model=pred["model"], n_frames=40,
                       mse=0.01, psnr=value, ssim=ssim, uiqi=0.3, lpips=None)
            rows.append(row)

    for (model, family), values in psnr.items():
        for episode, value in zip(episodes[family], values):
            add(_pred_row(D, model, model, ids[model], family, episode, uses_seeds=model == "vptwin",
                          k=10 if model == "vptwin" else 0), value)
    # the trivial references: copy-last family PSNR 26 / 24 (-> 25.00), SSIM 0.75; sim-seed0 20 / 21, SSIM 0.7
    for model, k, values, ssim in (("copy-last", 0, (26.0, 24.0), 0.75), ("sim-seed0", 10, (20.0, 21.0), 0.7)):
        for family, value in zip(episodes, values):
            for episode in episodes[family]:
                add(_pred_row(D, model, model, model, family, episode, k=k, uses_seeds=k > 0), value, ssim=ssim)
    if second_seed:  # training seed 1 of VPTwin-Core on grasp: 26 and 28 (family 27), SSIM 0.7
        for episode, value in zip(episodes["grasp_cup"], (26.0, 28.0)):
            add(_pred_row(D, "vptwin-s1", "vptwin", ids["vptwin"] + "-s1", "grasp_cup", episode, train_seed=1),
                value, ssim=0.7)
    add(_pred_row(D, "k0", "vptwin", ids["vptwin"], "grasp_cup", "g1", k=0), 20.0)
    for seed, value in enumerate((27.0, 28.0, 29.0)):
        add(_pred_row(D, f"k1-e{seed}", "vptwin", ids["vptwin"], "grasp_cup", "g1", k=1, seed=seed), value)
    # fail-context, k=1 on one grasp episode only (g2): the baseline must be scored on g2 alone (25), not g1+g2
    add(_pred_row(D, "fail-k1", "vptwin", ids["vptwin"], "grasp_cup", "g2", k=1, label="fail"), 27.5)
    # failure episodes of the drawer: failmix 21.0 vs success-only 20.0 (full), first frame
    add(_pred_row(D, "fm", "failmix", ids["vptwin"], "open_close_drawer", "f1", label="", outcome="failure"), 21.0)
    add(_pred_row(D, "so", "vptwin", ids["vptwin"], "open_close_drawer", "f1", label="", outcome="failure"), 20.0)
    db = tmp_path / "metrics.duckdb"
    con = connect(db, read_only=False)
    D.ensure_tables(con)
    D.insert(con, "predictions", D.PREDICTION_COLUMNS, [tuple(p[c] for c in D.PREDICTION_COLUMNS) for p in preds])
    D.insert(con, "episode_metrics", D.EPISODE_COLUMNS, [tuple(r[c] for c in D.EPISODE_COLUMNS) for r in rows])
    pooled = []
    for p in preds:
        for metric in ("fid", "fvd"):
            pooled.append((p["family"], p["setting"], p["model"], p["name"], p["context_k"], p["start_mode"],
                           p["eval_seed"], p["context_label"], metric, "skipped", None, None, None, "frames", 2048, 1,
                           ["weights missing"], "", ""))
    D.insert(con, "pooled_metrics", D.POOLED_COLUMNS, list({r[:9]: r for r in pooled}.values()))
    con.close()
    return db


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _row(text: str, first_cell: str) -> list[str]:
    for line in text.splitlines():
        cells = _cells(line)
        if cells and cells[0] == first_cell:
            return cells
    raise AssertionError(f"no table row starting with {first_cell!r}")


def test_report_tables_laid_out_as_the_paper(tmp_path):
    from evaluator.report import write_report

    db = _metric_db(tmp_path)
    steps = tmp_path / "steps.json"
    steps.write_text('[{"number": 1, "title": "record", "command": "vptwin record", "seconds": 12.5, '
                     '"code": "0.1.0+gabc1234"}, {"number": 2, "title": "rollouts", "command": "vptwin rollouts", '
                     '"seconds": 3.0, "code": "0.1.0+gdef5678"}]')
    write_report(db, tmp_path / "report", plots=False, steps=steps)
    text = (tmp_path / "report" / "report.md").read_text()
    main = text.split("## Full-episode video prediction (family-averaged)")[1].split("##")[0]
    # Family scores vptwin: grasp 30, drawer 26 -> 28.00 +- 2.83 (sample std of two); iws: 25, 23 -> 24.00 +- 1.41.
    vptwin = _row(main, "vptwin")
    iws = _row(main, "iws")
    header = _row(main, "Model")
    col = {name.split()[0]: i for i, name in enumerate(header)}
    assert vptwin[col["PSNR"]] == f"**28.00 ± {np.std([30.0, 26.0], ddof=1):.2f}**"
    assert iws[col["PSNR"]] == f"24.00 ± {np.std([25.0, 23.0], ddof=1):.2f}"
    assert vptwin[col["n"]] == "5 (2, 3)"  # test episodes: total, then per family in name order (grasp, drawer)
    assert vptwin[col["FID"]] == "skipped" and vptwin[col["LPIPS"]] == "skipped"
    assert header.index("PSNR ↑") > header.index("FVD ↓")  # the paper's column order
    counts = text.split("Sample counts per family")[1]
    assert _row(counts, "Grasp Cup")[1:] == ["2", "80", "8"]  # two 40-frame episodes: clips at 0, 8, 16, 24 each
    # context k: k=1 averages its three evaluation seeds (27, 28, 29 -> 28.00); k=0 is 20
    k_table = text.split("## Context-count ablation")[1].split("##")[0]
    assert _row(k_table, "PSNR ↑")[1:3] == ["20.00 ± 0.00", "28.00 ± 0.00"]
    # the main run (k=10) on the family the other ks cover: grasp's 30.00, not the grasp + drawer average 28.00
    assert _row(k_table, "PSNR ↑")[-1] == "30.00 ± 0.00" and _row(k_table, "n")[-1] == "2"
    # fail-context: B is iws on g2 only (25.00), C 27.50, n=1 marked as a small sample
    fail = [r for r in (_cells(line) for line in text.split("## Fail-context ablation")[1].splitlines())
            if r[:2] == ["Grasp Cup (vptwin, Measured-catalog)", "PSNR ↑"]]
    assert fail[0][2:6] == ["1*", "25.00", "**27.50**", "+2.50"]
    lpips = [r for r in (_cells(line) for line in text.split("## Fail-context ablation")[1].splitlines())
             if r[:2] == ["Grasp Cup (vptwin, Measured-catalog)", "LPIPS ↓"]]
    assert lpips[0][3:5] == ["skipped", "skipped"]  # a metric without weights reads skipped here too, not "—"
    failure = text.split("## Failure episodes")[1].split("##")[0]
    assert "failmix" in _row(failure, "Start")[3]  # Failmix first, as the paper
    assert _row(failure, "First frame")[:3] == ["First frame", "Open and Close Drawer", "1"]
    goals = text.split("## Goals")[1].split("##")[0]
    assert re.search(r"VPTwin-Core >= action-only \+ 3\.0 dB, Measured-catalog.*28\.00 vs 24\.00.*\*\*met\*\*", goals)
    assert re.search(r"k=0 below k=1.*20\.00 vs 28\.00 dB — \*\*met\*\*", goals)
    assert re.search(r"failmix >= success-only on drawer failures, first frame.*21\.00 vs 20\.00 dB — \*\*met\*\*",
                     goals)
    assert "**no data**" in goals  # the perturbed start was never replayed
    # both learned models against copy-last (25.00 / 0.750) and sim-seed0 (20.50 / 0.700): iws misses on PSNR
    assert re.search(r"- vptwin above copy-last and sim-seed0 .*PSNR 28\.00 vs copy-last 25\.00, sim-seed0 20\.50; "
                     r"SSIM 0\.800 vs copy-last 0\.750, sim-seed0 0\.700 — \*\*met\*\*", goals)
    assert re.search(r"- iws above copy-last and sim-seed0 .*PSNR 24\.00 vs copy-last 25\.00.* — \*\*MISSED\*\*", goals)
    # k=1 (28) over k=0 (20) against k=10 on the family the k runs cover (grasp, 30): 80 % of the gain
    assert re.search(r"k=1 recovers most .*k=0 20\.00, k=1 28\.00, k=10 30\.00 dB \(80% of the gain\) — \*\*met\*\*",
                     goals)
    # the step file's code versions reach the report (they were once dropped on reading, so it said "unrecorded")
    assert "The steps' outputs come from 2 code versions: 0.1.0+gabc1234, 0.1.0+gdef5678" in text
    assert "| 1 | record | 12.5 | 0.1.0+gabc1234 | `vptwin record` |" in text
    # the metric rows as CSV: every (prediction run, episode, horizon) of the database once, with its provenance
    import csv

    with open(tmp_path / "report" / "metric_rows.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 27  # 27 predictions of the hand-made set, full and prefix30 each
    (g1,) = [r for r in rows if (r["name"], r["episode_id"], r["horizon"]) == ("vptwin", "g1", "full")]
    assert (g1["family"], g1["setting"], g1["context_k"], g1["start_mode"], float(g1["psnr"])) == \
        ("grasp_cup", "measured-catalog", "10", "first", 29.0)
    assert g1["lpips"] == ""  # not computed: empty, not "None"


@pytest.mark.filterwarnings("ignore:No artists with labels")  # errorbar is stubbed: nothing to label
def test_metric_vs_k_plots_every_k_on_the_families_the_ablation_covers(tmp_path, monkeypatch):
    import duckdb
    from matplotlib.axes import Axes

    from evaluator.plots import metric_vs_k

    plotted = {}
    monkeypatch.setattr(Axes, "errorbar", lambda self, ks, means, **kw: plotted.update(zip(ks, means)))
    con = duckdb.connect(str(_metric_db(tmp_path)), read_only=True)
    assert metric_vs_k(con, tmp_path, ["iws", "vptwin"]) is not None
    # k runs on grasp only: k=10 is grasp's 30 (the main run's grasp + drawer mean would be 28)
    assert plotted[0] == 20.0 and plotted[1] == 28.0 and plotted[10] == 30.0


def test_steps_table_adds_share_and_code_columns_only_when_steps_ran_side_by_side_or_on_other_code():
    from evaluator.paper_tables import steps_table

    alone = [{"number": 1, "title": "record", "command": "vptwin record", "seconds": 3.0}]  # an older step list
    assert steps_table(alone)[0] == "| # | Step | Wall time (s) | Command |"
    assert steps_table(alone)[-3] == "| | total | 3.0 | |"
    assert steps_table(alone)[-1] == "Every step's outputs come from code unrecorded."
    side_by_side = alone + [{"number": n, "title": f"train {n}", "command": "vptwin train", "seconds": 10.0,
                             "share": 5.0, "code": "0.1.0+gabc1234"} for n in (2, 3)]
    lines = steps_table(side_by_side)
    assert lines[0] == "| # | Step | Wall time (s) | Share of the run (s) | Code | Command |"
    assert lines[2] == "| 1 | record | 3.0 | 3.0 | unrecorded | `vptwin record` |"
    assert lines[3] == "| 2 | train 2 | 10.0 | 5.0 | 0.1.0+gabc1234 | `vptwin train` |"
    assert lines[-3] == "| | total | 23.0 | 13.0 |  | |"
    assert lines[-1].startswith("The steps' outputs come from 2 code versions: 0.1.0+gabc1234, unrecorded")
    # a per-episode step whose episodes came from two versions names both; each version is listed once
    mixed = side_by_side + [{"number": 4, "title": "replay", "command": "vptwin replay", "seconds": 1.0,
                             "code": "0.1.0+gabc1234, 0.1.0+gdef5678"}]
    assert steps_table(mixed)[-1].startswith("The steps' outputs come from 3 code versions: 0.1.0+gabc1234, "
                                             "0.1.0+gdef5678, unrecorded (")


def test_training_seeds_are_averaged_in_the_main_table_and_their_spread_reported(tmp_path):
    from evaluator.report import write_report

    write_report(_metric_db(tmp_path, second_seed=True), tmp_path / "report", plots=False)
    text = (tmp_path / "report" / "report.md").read_text()
    main = text.split("## Full-episode video prediction (family-averaged)")[1].split("##")[0]
    col = {name.split()[0]: i for i, name in enumerate(_row(main, "Model"))}
    # grasp: seed 0 scores 30, seed 1 27 -> 28.5; drawer 26 -> 27.25 family-averaged
    assert _row(main, "vptwin")[col["PSNR"]].startswith("**27.25 ±")
    seeds = text.split("## Spread over training seeds")[1].split("##")[0]
    assert _row(seeds, "Measured-catalog")[1:] == ["Grasp Cup", "vptwin", "2", "0 / 1", "30.00 / 27.00",
                                                   "28.50 ± 2.12", "0.800 / 0.700", "0.750 ± 0.071"]
    assert "Open and Close Drawer" not in seeds  # one training seed there: no spread to report
    # the k=10 of the k=1 gain is the training seed the k runs used (seed 0: 30), not both seeds' 28.5
    assert re.search(r"k=1 recovers most .*k=10 30\.00 dB", text.split("## Goals")[1].split("##")[0])
    # a database scored before the seed columns existed, opened read-only: the seeds come from the run names
    import duckdb

    old = tmp_path / "old"
    old.mkdir()
    db = _metric_db(old, second_seed=True)
    con = duckdb.connect(str(db))
    con.execute("UPDATE predictions SET model_id = model_id || '-s0' WHERE name = 'vptwin'")
    con.execute("ALTER TABLE predictions DROP COLUMN train_seed")
    con.execute("ALTER TABLE predictions DROP COLUMN stage1_seed")
    con.close()
    write_report(db, old / "report", plots=False)
    old_seeds = (old / "report" / "report.md").read_text().split("## Spread over training seeds")[1].split("##")[0]
    assert _row(old_seeds, "Measured-catalog")[1:5] == ["Grasp Cup", "vptwin", "2", "0 / 1"]
    one_seed = tmp_path / "one-seed"
    one_seed.mkdir()
    write_report(_metric_db(one_seed), one_seed / "report", plots=False)
    assert "## Spread over training seeds" not in (one_seed / "report" / "report.md").read_text()


# -- the micro scale, end to end ---------------------------------------------------------------------------------


def _statuses(stdout: str) -> dict[str, str]:
    """Step title -> 'cached' | seconds line, from the bench's progress output."""
    found, title = {}, None
    for line in stdout.splitlines():
        if line.startswith("== ["):
            title = line.split("] ", 1)[1]
        elif title and line.startswith("   "):
            found[title] = line.strip()
            title = None
    return found


@pytest.mark.slow
def test_bench_micro_end_to_end_then_cached_then_one_changed_episode(tmp_path):
    out = tmp_path / "bench"
    # --jobs 2: the training steps run as child processes, two at a time; the second run, --jobs 1 (one at a time,
    # in process), must find them done (how a step runs is not part of its key)
    first = run_cli("bench", "--scale", "micro", "--out", out, "--jobs", "2", timeout=1800)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    assert "started beside 1 other step(s)" in first.stdout and any((out / ".bench" / "logs").glob("train__*.log"))
    for command in ("$ vptwin record", "$ vptwin rollouts", "$ vptwin failures", "$ vptwin train --stage 1 --family",
                    "--context none", "--context sim", "$ vptwin replay", "--context-seeds failed",
                    "--context-slots 3", "--failmix", "--start perturbed", "$ vptwin eval", "$ vptwin report"):
        assert command in first.stdout, command
    report = (out / "report" / "report.md").read_text()
    for part in ("## Goals", "## Full-episode video prediction", "Sample counts per family",
                 "## Context-count ablation", "## Matched test context", "## Bench steps", "skipped"):
        assert part in report, part
    for model in ("vptwin", "iws", "copy-last", "sim-seed0"):
        assert f"| {model} |" in report, model
    # the micro banks hold 3 seeds: the k=1 gain is measured against that full k, not a k=10 it never ran
    gain = next(line for line in report.splitlines() if line.startswith("- k=1 recovers most"))
    assert "k=3 gain" in gain and "no data" not in gain, gain
    # Stage 2 and the checkpoint replays share the family's encoded clips (one entry per clip, not per model).
    assert "--latent-cache latents" in first.stdout and any((out / "latents").rglob("*.safetensors"))

    files = [p for p in out.rglob("*") if p.is_file() and ".bench" not in p.parts]
    mtimes = {p: p.stat().st_mtime_ns for p in files}
    second = run_cli("bench", "--scale", "micro", "--out", out, "--jobs", "1", timeout=900)
    assert second.returncode == 0, second.stderr[-3000:]
    statuses = _statuses(second.stdout)
    assert statuses and all(s.startswith(("cached", "no episodes")) for s in statuses.values()), statuses
    assert {p: p.stat().st_mtime_ns for p in files} == mtimes

    # Change one test episode's log: its banks and replays are redone, training (train split only) is not.
    from replay import open_log
    from schemas.artifacts import is_derived

    test_logs = []
    for p in sorted((out / "real").glob("*.mcap")):
        if not is_derived(p):
            with open_log(p) as log:
                if log.meta.split == "test":
                    test_logs.append(p)
    changed = test_logs[0]
    _rewrite_one_pixel(changed)
    third = run_cli("bench", "--scale", "micro", "--out", out, timeout=1800)
    assert third.returncode == 0, third.stdout[-3000:] + third.stderr[-3000:]
    statuses = _statuses(third.stdout)
    for title, status in statuses.items():
        if title.startswith("train"):
            assert status == "cached", (title, status)
        if title.startswith(("build the", "replay the")):
            assert status.endswith("1 of 1 episodes)") or "1 of" in status, (title, status)
    assert changed.name in third.stdout


def _rewrite_one_pixel(path: Path) -> None:
    """The same actions, joint states and object poses; one pixel of every frame changed (new bytes, and a
    bank that repeats the frames changes with it)."""
    from recorder import EpisodeWriter
    from replay import open_log

    with open_log(path) as log:
        meta = log.meta
        t_ns, frames, actions = log.frames_and_actions()
        _, q = log.joint_states()
        _, names, pos, quat = log.object_poses()
    frames = frames.copy()
    frames[:, 0, 0, 0] ^= 1
    with EpisodeWriter(path, meta, overwrite=True) as w:
        for i, t in enumerate(t_ns):
            w.add_step(int(t), frame=frames[i], action=actions[i], joint_state=q[i],
                       object_poses=(names, pos[i], quat[i]))


def test_bench_commands_do_not_depend_on_the_callers_working_directory(tmp_path, monkeypatch):
    """Steps name files relative to the output folder, so their commands (and keys) are the same from any cwd."""
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench

    printed = []
    for cwd in (tmp_path, tmp_path / "a" / "b"):
        cwd.mkdir(parents=True, exist_ok=True)
        monkeypatch.chdir(cwd)
        lines: list[str] = []
        result = Bench(get_scale("micro"), tmp_path / "out", echo=lines.append).run(dry_run=True)
        assert all(r.status == "planned" for r in result.steps)
        printed.append([line for text in lines for line in text.splitlines() if line.startswith("$ vptwin")])
    assert printed[0] == printed[1] and len(printed[0]) == len(result.steps)
    assert "--out real" in " ".join(printed[0])


def test_bench_bad_input_is_one_line_and_exit_1(tmp_path, capsys):
    from vptwin_rt.cli import main

    assert main(["bench", "--families", "grasp_cup,nope", "--out", str(tmp_path / "o"), "--dry-run"]) == 1
    err = capsys.readouterr().err
    assert err.strip() == ("vptwin bench: --families: unknown family 'nope'; expected some of wipe_table, grasp_cup, "
                           "pickup_cup_cloth, remove_cloth, open_close_drawer, place_cube_drawer")
    (tmp_path / "file").write_text("x")
    assert main(["bench", "--out", str(tmp_path / "file")]) == 1
    assert "exists and is not a directory" in capsys.readouterr().err
    assert main(["bench", "--jobs", "0", "--out", str(tmp_path / "o"), "--dry-run"]) == 1
    assert capsys.readouterr().err.strip() == "vptwin bench: --jobs must be at least 1, got 0"


def test_a_changed_default_of_the_model_size_changes_every_training_steps_key(tmp_path, monkeypatch):
    """Upgrading to a size whose defaults changed (here the residual base) must retrain in an old bench
    folder: a key over the size's name alone would call the old models done."""
    from dataclasses import dataclass

    from vptwin_rt.bench.cache import step_key
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench
    from vptwin_rt.predictor import config as predictor_config

    def train_keys():
        bench = Bench(get_scale("micro"), tmp_path / "out", echo=lambda line: None)
        return {s.id: step_key(s.params, {}) for s in bench.steps() if s.id.startswith("train/")}

    before = train_keys()

    @dataclass(frozen=True)
    class ChangedMicro(predictor_config.MicroConfig):
        dyn_residual_base: str = "previous"

    monkeypatch.setitem(predictor_config.CONFIGS, "micro", ChangedMicro)
    after = train_keys()
    assert before and before.keys() == after.keys()
    assert all(before[i] != after[i] for i in before)


def test_small_scale_plan_and_planning_steps(tmp_path):
    """What the small scale trains and replays, and the planning steps: a wrong seed rule, a k-ablation on the
    wrong setting or a planner judging with the success-only model instead of the failure-aware one is caught."""
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench

    scale = get_scale("small", ("grasp_cup", "wipe_table"))
    bench = Bench(scale, tmp_path / "out", planner_trials=3, echo=lambda line: None)
    ids = [s.id for s in bench.steps()]
    trained = {i.removeprefix("train/") for i in ids if i.startswith("train/") and "/stage1" not in i}
    assert trained == {
        "grasp_cup/measured-catalog/vptwin-s0", "grasp_cup/measured-catalog/vptwin-s1",
        "grasp_cup/measured-catalog/vptwin-s2",
        "grasp_cup/measured-catalog/iws-s0", "grasp_cup/measured-catalog/iws-s1", "grasp_cup/measured-catalog/iws-s2",
        "grasp_cup/measured-catalog/vptwin3slot-s0",
        "grasp_cup/vlm-authored/vptwin-s0", "grasp_cup/vlm-authored/iws-s0", "grasp_cup/vlm-authored/failmix-s0",
        "wipe_table/measured-catalog/vptwin-s0", "wipe_table/measured-catalog/iws-s0",
        "wipe_table/vlm-authored/vptwin-s0", "wipe_table/vlm-authored/iws-s0"}
    # each training seed has its own stage 1, trained with that seed, and both models of the seed start from it
    # (catches: a seed spread that shares seed 0's stage 1 and so covers stage 2 only)
    assert {i for i in ids if "/stage1" in i} == {"train/grasp_cup/stage1", "train/grasp_cup/stage1-s1",
                                                  "train/grasp_cup/stage1-s2", "train/wipe_table/stage1"}
    by_id = {s.id: s for s in bench.steps()}
    for seed, core in ((0, "core"), (1, "core-s1"), (2, "core-s2")):
        stage1 = by_id["train/grasp_cup/stage1" + (f"-s{seed}" if seed else "")].argv(None)
        assert stage1[stage1.index("--seed") + 1] == str(seed) and stage1[stage1.index("--out") + 1].endswith(core)
        for model in ("vptwin", "iws"):
            step = by_id[f"train/grasp_cup/measured-catalog/{model}-s{seed}"]
            argv = step.argv(None)
            assert argv[argv.index("--stage1") + 1].endswith(f"models/grasp_cup/{core}")
            assert step.needs == ("train/grasp_cup/stage1" + (f"-s{seed}" if seed else ""),)
    k_replays = {i for i in ids if "/vptwin-k" in i and i.startswith("replay/")}
    assert k_replays and all(i.startswith("replay/measured-catalog/grasp_cup/") for i in k_replays)
    assert "replay/vlm-authored/grasp_cup/vptwin-fail-k1" in ids  # fail-context runs in both settings
    # and on every family, not only the ablation ones (whose test banks may hold no failed rollout)
    assert {"replay/measured-catalog/wipe_table/vptwin-fail-k1", "replay/vlm-authored/wipe_table/vptwin-fail-k3"} \
        <= set(ids)
    assert not any(i.startswith("replay/measured-catalog/wipe_table/vptwin-k") for i in ids)
    planning = [s for s in bench.steps() if s.id.startswith(("plan/", "train-policy/"))]
    assert [s.id for s in planning] == ["plan/grasp_cup/vptwin", "plan/grasp_cup/sim-only", "train-policy/grasp_cup",
                                        "plan/grasp_cup/open-loop"]
    vptwin = planning[0].argv(None)
    assert vptwin[vptwin.index("--predictor") + 1].endswith("models/grasp_cup/vlm-authored/failmix-s0")
    assert "--critic" in vptwin and "--critic" not in planning[3].argv(None)
    # the planners run side by side under --jobs, each after what it reads (catches: the open-loop trials
    # starting before their policy is trained, or VPTwin's before its failure-aware model)
    assert all(s.concurrent for s in planning)
    assert planning[0].needs == ("train/grasp_cup/vlm-authored/failmix-s0",) and planning[1].needs == ()
    assert planning[3].needs == ("train-policy/grasp_cup",)
    # how many threads a planner runs on is not what it computes (catches: a cached planning step redone
    # because --jobs changed its thread count)
    for step in planning:
        assert "--threads" in step.argv(None) and "--threads" not in json.dumps(step.params)


def test_the_six_single_family_shards_run_what_the_six_family_bench_runs(tmp_path):
    """Shards are committed family by family: `--families F` must plan F's part of the full bench, no more (catches
    a family without ablations that takes them on when run alone: three training seeds and every ablation on
    wipe_table's shard, twice its share of the run)."""
    from vptwin_rt.bench.plan import FAMILIES, get_scale
    from vptwin_rt.bench.protocol import Bench

    def trained(families):
        bench = Bench(get_scale("small", families), tmp_path / "out", echo=lambda line: None)
        return {s.id for s in bench.steps() if s.id.startswith("train/")}

    whole = trained(None)
    shards = [trained((f,)) for f in FAMILIES]
    assert set().union(*shards) == whole
    assert sum(len(s) for s in shards) == len(whole)  # no family's training step planned twice
    assert trained(("wipe_table",)) == {"train/wipe_table/stage1", "train/wipe_table/measured-catalog/vptwin-s0",
                                        "train/wipe_table/measured-catalog/iws-s0",
                                        "train/wipe_table/vlm-authored/vptwin-s0",
                                        "train/wipe_table/vlm-authored/iws-s0"}


def test_a_shard_without_a_planning_family_scores_no_trials_folder(tmp_path):
    """`--planner-trials 30` on a family the planner does not run: no planning step, and the eval step must not
    be handed a trials folder nothing writes (the wipe_table shard stopped there: 'vptwin eval: trials: no such
    file'); a planning family's shard scores it."""
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench

    def steps(family):
        bench = Bench(get_scale("small", (family,)), tmp_path / family, planner_trials=30, echo=lambda line: None)
        return {s.id: s for s in bench.steps()}

    def scores_trials(step) -> bool:
        return any(a.endswith("trials") for a in step.argv(None))

    wipe, grasp = steps("wipe_table"), steps("grasp_cup")
    assert not any(i.startswith("plan/") for i in wipe) and not scores_trials(wipe["eval"])
    assert any(i.startswith("plan/") for i in grasp) and scores_trials(grasp["eval"])


def test_a_training_steps_checkpoint_to_resume_from_is_read_from_its_own_folder(tmp_path):
    """The small scale's training steps find an interrupted run's checkpoint in their own output folder (its
    step count toward the scale's steps), and a stage-2 step only on the stage 1 it started from."""
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench
    from vptwin_rt.predictor import checkpoint as ckpt
    from vptwin_rt.predictor.config import make_config

    scale = get_scale("small", ("grasp_cup",))
    out = tmp_path / "out"
    steps = {s.id: s for s in Bench(scale, out, echo=lambda line: None).steps() if s.resumable is not None}
    assert all(step.resumable() == 0 for step in steps.values())  # nothing there yet
    # seed 1's stage-2 models start from seed 1's own stage 1
    stage1, model = out / "models/grasp_cup/core-s1", out / "models/grasp_cup/measured-catalog/iws-s1"
    for folder, stage, done, total in ((stage1, 1, 1500, 1500), (model, 2, 500, scale.stage2_steps)):
        folder.mkdir(parents=True)
        manifest = ckpt.new_manifest(make_config(scale.config), "grasp_cup")
        manifest["stages"] = {str(stage): {"steps": done, "total_steps": total, "seed": 1}}
        ckpt.write_manifest(folder, manifest)
        (folder / ckpt.state_file(stage)).write_bytes(b"state")
    (stage1 / ckpt.weights_file(1)).write_bytes(b"stage 1")
    (model / ckpt.weights_file(1)).write_bytes(b"stage 1")
    assert steps["train/grasp_cup/stage1-s1"].resumable() == 0  # finished
    assert steps["train/grasp_cup/measured-catalog/iws-s1"].resumable() == 500
    assert steps["train/grasp_cup/measured-catalog/iws-s0"].resumable() == 0
    (stage1 / ckpt.weights_file(1)).write_bytes(b"another stage 1")
    assert steps["train/grasp_cup/measured-catalog/iws-s1"].resumable() == 0


def test_stamps_name_the_code_that_made_their_outputs_and_a_partly_redone_step_both(tmp_path):
    """A step's key does not cover the code, so its stamp records the version: a per-episode step that redid
    one episode under new code and kept the others lists both versions."""
    from vptwin_rt.bench.cache import Cache
    from vptwin_rt.provenance import code_version

    src, out = tmp_path / "src", tmp_path / "out"
    src.mkdir()
    for i in range(2):
        (src / f"ep{i}").write_bytes(bytes(range(i, i + 40)))
    calls: list[list[str]] = []
    steps = _toy_bench(tmp_path, calls).run().steps
    assert [r.code for r in steps] == [code_version()] * 2
    cache = Cache(out)
    stamp = cache.read("split")
    stamp.code = "0.0.9+gold0000"  # as an older version of the toolkit left it
    cache.write(stamp)
    assert _toy_bench(tmp_path, calls).run().steps[0].code == "0.0.9+gold0000"  # cached: the old version
    (src / "ep1").write_bytes(b"changed")
    assert _toy_bench(tmp_path, calls).run().steps[0].code == ", ".join(sorted([code_version(), "0.0.9+gold0000"]))


_TERM_SCRIPT = """
import pathlib, subprocess, sys
from vptwin_rt.bench import executor, protocol, run_bench

out = pathlib.Path(sys.argv[1])
def spawn(argv, log):  # a training step that runs until it is stopped
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    (out / "child.pid").write_text(str(child.pid))
    return child
def steps(self):
    return [executor.Step("train/x", "train x", {}, lambda _: ["train"], concurrent=True),
            executor.Step("train/y", "train y", {}, lambda _: ["train"], concurrent=True)]
executor._spawn, protocol.Bench.steps = spawn, steps
try:
    run_bench("micro", out, jobs=2)
except KeyboardInterrupt:
    sys.exit(130)
"""


def test_sigterm_stops_the_bench_with_the_training_steps_running_beside_it(tmp_path):
    """A `kill` of a bench once left its training children running as orphans (Python's default SIGTERM does
    not unwind), writing into folders a resumed run then trained into too."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    out.mkdir()
    bench = subprocess.Popen([sys.executable, "-c", _TERM_SCRIPT, str(out)], stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not (out / "child.pid").is_file() or not (out / "child.pid").read_text():
        assert time.monotonic() < deadline and bench.poll() is None, "the step never started"
        time.sleep(0.1)
    time.sleep(0.5)  # let the loop reach its wait
    child = int((out / "child.pid").read_text())
    bench.send_signal(signal.SIGTERM)
    assert bench.wait(timeout=30) == 130
    try:
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            os.kill(child, 0)  # raises once the step is gone
            if Path(f"/proc/{child}/stat").read_text().split(") ")[1].startswith("Z"):
                break  # ended, not yet reaped
            time.sleep(0.1)
        else:
            os.kill(child, signal.SIGKILL)
            pytest.fail("the training step outlived the bench")
    except (ProcessLookupError, FileNotFoundError):
        pass


def test_a_scale_whose_attempts_give_a_family_no_test_episode_stops_before_anything_runs(tmp_path):
    """Micro's six attempts over place_cube_drawer's variants put no episode in its test split: the bench must say
    so up front, not record, train and replay to stop at eval with 'predictions: no such file'."""
    out = tmp_path / "out"
    r = run_cli("bench", "--scale", "micro", "--families", "place_cube_drawer", "--out", out)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        "vptwin bench: --families place_cube_drawer: the micro scale's 6 attempts give place_cube_drawer no test "
        "episode to score; use --scale small"]
    assert not out.exists()
    assert run_cli("bench", "--scale", "micro", "--families", "grasp_cup", "--out", out, "--dry-run").returncode == 0
