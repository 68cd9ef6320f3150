"""The open-loop policy baseline: chunk targets, overfitting a known sequence, temporal ensembling, a trial log
with no acceptance decision scored "na" by `vptwin eval`, and refused checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import write_episode

torch = pytest.importorskip("torch")

TINY = dict(image_size=16, chunk=4, width=32, channels=(8, 16), layers=1, heads=2)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _linear_demo(n: int = 16, size: int = 16):
    """Actions a_t = base + slope * t (a different slope per joint); frame t shows a bright column at x = t;
    the joint state lags the action by one step, as a position-controlled arm's does."""
    from vptwin_rt.policy.train import Demo

    slope = np.linspace(0.02, 0.1, 14, dtype=np.float32)
    actions = (0.3 + slope[None] * np.arange(n, dtype=np.float32)[:, None]).astype(np.float32)
    states = np.concatenate([actions[:1], actions[:-1]])
    frames = np.zeros((n, size, size, 3), np.uint8)
    for t in range(n):
        frames[t, :, t % size] = 255
    return Demo("linear", frames, states, actions), slope


def test_chunk_indices_are_t_to_t_plus_k_minus_1_then_the_last_step():
    from vptwin_rt.policy.train import chunk_indices

    assert chunk_indices(10, 0, 4).tolist() == [0, 1, 2, 3]
    assert chunk_indices(10, 5, 4).tolist() == [5, 6, 7, 8]
    assert chunk_indices(10, 8, 4).tolist() == [8, 9, 9, 9]  # past the end: the final (hold) action


def test_policy_overfits_a_linear_sequence_with_aligned_chunks(tmp_path):
    """After overfitting, the chunk predicted at step t is actions t..t+K-1: its mean error is under 0.4 of one
    step's change per joint and under half its distance to the chunks shifted by one step either way. Targets
    built one step off (t+1..t+K or t-1..t+K-2) put the prediction a whole step (mean ~0.9 with the padded tail)
    from the aligned chunk, so both checks fail."""
    from vptwin_rt.policy import checkpoint
    from vptwin_rt.policy.model import PolicyConfig
    from vptwin_rt.policy.train import chunk_indices, train_policy

    demo, slope = _linear_demo()
    result = train_policy([demo], tmp_path / "pol", "grasp_cup", PolicyConfig(**TINY), steps=300, seed=0, batch=16,
                          lr=3e-3, progress=False)
    assert result.losses[-1] < result.losses[0] / 10
    model, manifest = checkpoint.load(tmp_path / "pol")  # what was saved, normalisation included
    assert manifest["config"]["horizon"] == len(demo.actions) and manifest["family"] == "grasp_cup"
    n, k = len(demo.actions), model.config.chunk
    steps = torch.arange(n)
    pred = model.predict(torch.from_numpy(demo.frames), torch.from_numpy(demo.states), steps).numpy()
    want = np.stack([demo.actions[chunk_indices(n, t, k)] for t in range(n)])
    assert pred.shape == (n, k, 14)
    err = (np.abs(pred - want) / slope).mean()  # in units of one step's change of each joint
    assert err < 0.4, f"mean error {err:.2f} steps"
    for shift in (1, -1):
        shifted = np.stack([demo.actions[chunk_indices(n, min(max(t + shift, 0), n - 1), k)] for t in range(n)])
        off = (np.abs(pred - shifted) / slope).mean()
        assert err < 0.5 * off, f"mean error {err:.2f} steps, {off:.2f} to the chunks shifted by {shift}"


def test_temporal_ensemble_and_chunk_execution_replay_a_perfect_policy():
    """Given chunks that are exactly the future actions, both executions emit action t at step t."""
    from vptwin_rt.policy.run import PolicyController, TemporalEnsemble

    actions = np.arange(30, dtype=np.float64)[:, None] * np.ones(14)
    k = 5
    ens = TemporalEnsemble()
    for t in range(25):
        ens.add(t, actions[t:t + k])
        assert np.allclose(ens.action(t), actions[t])
    ens = TemporalEnsemble(m=0.5)  # disagreeing chunks: the oldest prediction weighs most (ACT)
    ens.add(0, np.zeros((2, 14)))
    ens.add(1, np.ones((2, 14)))
    ens.action(0)
    assert 0 < ens.action(1)[0] < 0.5

    class Oracle:
        class config:
            chunk = k

        def predict(self, frames, states, steps):
            return torch.from_numpy(actions[int(steps[0]):int(steps[0]) + k][None])

    class Obs:
        frame = np.zeros((4, 4, 3), np.uint8)
        joint_state = np.zeros(14)

    for execution in ("ensemble", "chunk"):
        act = PolicyController(Oracle(), execution)
        assert np.allclose([act(Obs, i)[0] for i in range(20)], np.arange(20))


def _checkpoint(directory: Path, horizon: int = 20) -> Path:
    """An untrained policy whose actions sit near the arms' home pose (normalisation mean = home)."""
    from vptwin_rt.policy import checkpoint
    from vptwin_rt.policy.model import ChunkPolicy, PolicyConfig
    from vptwin_rt.world.rig import home_q14

    config = PolicyConfig(**{**TINY, "image_size": 32}, horizon=horizon)
    torch.manual_seed(0)
    model = ChunkPolicy(config)
    home = torch.as_tensor(home_q14(), dtype=torch.float32)
    model.set_normalisation(home[None] + torch.zeros(2, 14), home[None] + torch.zeros(2, 14))
    checkpoint.save(directory, model, {"format": checkpoint.FORMAT, "family": "grasp_cup",
                                       "config": config.to_dict(), "training": {}})
    return directory


def test_open_loop_trial_log_has_no_decision_and_eval_scores_it_na(tmp_path, capsys, monkeypatch):
    import duckdb

    import evaluator.eval as E
    from evaluator.metrics import WeightsConfig
    from evaluator.paper_tables import critic_table
    from replay import open_log
    from replay.validate import validate
    from schemas import topics
    from vptwin_rt.cli import main

    policy = _checkpoint(tmp_path / "policy")
    out = tmp_path / "trials"
    assert main(["plan", "--family", "grasp_cup", "--planner", "open-loop", "--policy", str(policy), "--trials", "1",
                 "--placement", "center", "--size", "32", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    (trial,) = summary["logs"]
    assert trial["no_decision"] is True and summary["critic"]["n_decided"] == 0
    path = Path(trial["path"])
    assert path.parent == out and validate(path) == []
    with open_log(path) as log:
        (_, outcome), = log.trial_outcomes()
        assert outcome.no_decision and outcome.planner == "open-loop"
        assert outcome.executed_success == trial["executed_success"]
        assert len(log.actions()[0]) == len(log.joint_states()[0]) == len(log.frames()[0]) == 20  # the horizon
        assert len(log.object_poses()[0]) == 20
        assert log.meta.provenance["policy"].startswith("policy@") and log.meta.outcome in ("success", "failure")
        assert log.records(topics.VERDICT) == []  # nothing judged

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    monkeypatch.delenv("VPTWIN_WEIGHTS_DIR", raising=False)
    db = tmp_path / "m.duckdb"
    E.evaluate([out], E.EvalConfig(db=db, weights=WeightsConfig(weights_dir=tmp_path), skip_unavailable=True,
                                   size=0, progress=False))
    con = duckdb.connect(str(db), read_only=True)
    try:
        table = critic_table(con)
        (row,) = con.execute('SELECT planner, n_trials, n_decided, "precision", success_rate FROM critic_scores')\
            .fetchall()
    finally:
        con.close()
    successes = int(outcome.executed_success)
    assert row == ("open-loop", 1, 0, None, float(successes))
    assert f"| open-loop | {successes}/1 | na | na | na |" in table


@pytest.mark.parametrize("damage", ["garbage", "missing", "truncated"])
def test_a_damaged_policy_checkpoint_is_refused_with_one_line(tmp_path, capsys, damage):
    from vptwin_rt.cli import main
    from vptwin_rt.policy import checkpoint

    policy = _checkpoint(tmp_path / "policy")
    weights = policy / checkpoint.WEIGHTS_FILE
    if damage == "garbage":
        weights.write_bytes(b"\x00not a safetensors file" * 10)
    elif damage == "missing":
        weights.unlink()
    else:
        weights.write_bytes(weights.read_bytes()[:100])
    rc = main(["plan", "--family", "grasp_cup", "--planner", "open-loop", "--policy", str(policy), "--trials", "1",
               "--out", str(tmp_path / "trials")])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("vptwin plan: ") and str(policy) in err
    assert ("missing policy.safetensors" if damage == "missing" else "unreadable weights") in err
    assert not (tmp_path / "trials").exists() or not list((tmp_path / "trials").iterdir())  # nothing half-written


def test_plan_open_loop_needs_a_policy_and_a_matching_family(tmp_path, capsys):
    from vptwin_rt.cli import main

    assert main(["plan", "--family", "grasp_cup", "--planner", "open-loop", "--trials", "1",
                 "--out", str(tmp_path / "t")]) == 1
    assert "needs --policy" in capsys.readouterr().err
    policy = _checkpoint(tmp_path / "policy")
    assert main(["plan", "--family", "open_close_drawer", "--planner", "open-loop", "--policy", str(policy),
                 "--trials", "1", "--out", str(tmp_path / "t")]) == 1
    assert "trained on 'grasp_cup'" in capsys.readouterr().err


def test_train_policy_from_logs_through_the_cli(tmp_path, capsys):
    from vptwin_rt.cli import main
    from vptwin_rt.policy import checkpoint

    logs = tmp_path / "logs"
    logs.mkdir()
    write_episode(logs / "a.mcap", n=12, size=16)
    write_episode(logs / "b.mcap", n=10, size=16, outcome="failure")  # failures never train
    write_episode(logs / "c.mcap", n=10, size=16, family="wipe_table")  # another task
    out = tmp_path / "pol"
    assert main(["train-policy", "--family", "grasp_cup", "--logs", str(logs), "--out", str(out), "--steps", "3",
                 "--image-size", "16", "--chunk", "4", "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 1 and summary["steps"] == 3
    model, manifest = checkpoint.load(out)
    assert manifest["config"]["horizon"] == 12 and list(manifest["training"]["data"]) == [str(logs / "a.mcap")]
    assert torch.allclose(model.action_mean, torch.full((14,), 5.5 * 0.01))  # normalisation saved with weights
    assert main(["train-policy", "--family", "open_close_drawer", "--logs", str(logs), "--out", str(out),
                 "--quiet"]) == 1
    assert "successful 'train'-split 'open_close_drawer' demonstration" in capsys.readouterr().err
