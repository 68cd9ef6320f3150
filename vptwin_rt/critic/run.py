"""Running the matched critic experiment: the pool spread and the bank vote's m chosen on val, then the trials.

A work folder holds one family at one gap:

    WORK/build.json          what the runs were made with (family, gap, predictor checkpoint hash, demos, spread,
                             seeds, size, candidates, code and package versions); val and test must agree on it
    WORK/choices.json        the val-chosen spread and bank-vote m, each with the command that chose it
    WORK/<split>/<trial>.json    one trial's candidate rows (written when the trial is done: the resume unit)
    WORK/<split>/<trial>-cK.mcap the candidate's log (real trajectory, plans, chunks, verdicts, judge stills)

`vptwin critic spread` and `vptwin critic choose` read val only and refuse test; `vptwin critic run --split test`
needs both choices and the val run's model build.
"""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from evaluator.critic import confusion_scores
from vptwin_rt.critic import pool as P
from vptwin_rt.critic import protocol
from vptwin_rt.device import recorded_of, resolve_device
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import atomic_write_text, file_sha256
from vptwin_rt.planner.backend import OfflineBackend
from vptwin_rt.planner.derive import check_checkpoint, derive_note, load_strips
from vptwin_rt.planner.judge import load_judge_predictor
from vptwin_rt.planner.trial import vlm_records
from vptwin_rt.predictor.interface import load_predictor
from vptwin_rt.progress import progress_bar
from vptwin_rt.provenance import code_version, library_versions
from vptwin_rt.world import ik as ikm
from vptwin_rt.world import rig
from vptwin_rt.world.proxy_real import T0_NS

if TYPE_CHECKING:
    from vptwin_rt.config.critic import CriticRunConfig, CriticSpreadConfig

SPREADS = (1.0, 2.0, 3.0, 4.0, 6.0)  # --spread values the calibration tries, smallest first
FAIL_SHARE = (0.3, 0.7)  # the pool's failure share the spread is chosen for (on val)
CALIBRATION_TRIALS = 10
PACKAGES = ("mujoco", "numpy", "scipy", "torch", "opencv-python-headless")


def _check(cfg: CriticSpreadConfig | CriticRunConfig, seeds: int = 1, spread: float | None = None) -> None:
    """What the experiment can run: its families and splits, two candidates or more, 1..10 seeds, a positive
    spread and a folder of demonstrations (a spread calibration has no --seeds or --spread)."""
    if cfg.family not in P.OBJECT_KIND:
        raise VPTwinError(f"the critic experiment covers {', '.join(P.OBJECT_KIND)}, not {cfg.family!r}")
    if cfg.split not in protocol.SPLITS:
        raise VPTwinError(f"--split must be one of {', '.join(protocol.SPLITS)}, got {cfg.split!r}")
    if cfg.candidates < 2:
        raise VPTwinError(f"--candidates must be at least 2, got {cfg.candidates}")
    if not 1 <= seeds <= 10:
        raise VPTwinError(f"--seeds must be 1..10, got {seeds}")
    if spread is not None and not (np.isfinite(spread) and spread > 0):
        raise VPTwinError(f"--spread must be a positive number, got {spread}")
    if not cfg.demos_dir.is_dir():
        raise VPTwinError(f"--demos {cfg.demos}: not a folder of recorded demonstrations")


def package_versions() -> dict[str, str]:
    return library_versions(PACKAGES)


def read_json(path: Path, what: str) -> dict:
    """A work folder's JSON record, or one line naming the file (a damaged or foreign file is no traceback)."""
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise VPTwinError(f"{path}: damaged {what} ({exc})") from None
    if not isinstance(doc, dict):
        raise VPTwinError(f"{path}: not a {what} (a JSON object was expected)")
    return doc


def read_choices(work: Path) -> dict:
    path = work / "choices.json"
    return read_json(path, "choices file; choose again (vptwin critic spread / choose)") if path.is_file() else {}


def _write_choice(work: Path, key: str, value: dict) -> None:
    choices = read_choices(work)
    choices[key] = {**value, "command": shlex.join(["vptwin", *sys.argv[1:]]) if sys.argv[1:] else ""}
    work.mkdir(parents=True, exist_ok=True)
    atomic_write_text(work / "choices.json", json.dumps(choices, indent=1, sort_keys=True) + "\n")


def _refuse_test(split: str, what: str) -> None:
    if split != "val":
        raise VPTwinError(f"{what} is chosen on val trials only; --split {split} is refused (the test trials run "
                          "once, at the end, with the val choices)")


def _backend(spread: float, backend=None, vlm=None):
    """`backend` (default: the one the `BackendOptions` `vlm` ask for, else the offline rules) at `spread`, and
    the arms' kinematics."""
    kin = {arm: ikm.ArmKinematics(arm) for arm in rig.ARMS}
    backend = backend or (vlm.planner_backend(kin) if vlm is not None else OfflineBackend(kin))
    backend.spread_scale, backend.spread_floor_m = spread, spread * P.SPREAD_FLOOR_M
    return backend, kin


def _note(demos: Path, family: str):
    note = derive_note(demos, family)
    return note, load_strips(demos, note)


def calibrate_spread(cfg: CriticSpreadConfig, spreads: tuple[float, ...] = SPREADS, echo=print) -> float:
    """The smallest --spread whose pool fails in the proxy-real world at a share within FAIL_SHARE on the first
    `cfg.trials` val trials (default CALIBRATION_TRIALS; else the one closest to half); written to choices.json
    with every share measured."""
    _refuse_test(cfg.split, "the pool spread")
    _check(cfg)
    family, gap, work, candidates, size = cfg.family, cfg.gap, cfg.work_dir, cfg.candidates, cfg.size
    trials = cfg.trials or CALIBRATION_TRIALS
    note, strips = _note(cfg.demos_dir, family)
    shares: dict[str, float] = {}
    for spread in spreads:
        backend, kin = _backend(spread)
        outcomes = []
        for trial in protocol.trials(family, cfg.split, trials):
            setup = P.setup_trial(trial, size, gap, backend, work / "twins")
            for cand in P.build_candidates(setup, backend, None, note, strips, candidates, 1, size, work / "twins",
                                           kin, judge=False):
                outcomes.append(P.run_real(setup, cand, size, gap, None, backend.backend_id, {}).success)
        shares[f"{spread:g}"] = 1 - float(np.mean(outcomes))
        echo(f"spread {spread:g}: {sum(not o for o in outcomes)} of {len(outcomes)} candidates fail "
             f"({shares[f'{spread:g}']:.2f})")
    inside = [s for s in spreads if FAIL_SHARE[0] <= shares[f"{s:g}"] <= FAIL_SHARE[1]]
    chosen = inside[0] if inside else min(spreads, key=lambda s: abs(shares[f"{s:g}"] - 0.5))
    _write_choice(work, "spread", {"value": chosen, "fail_share": shares, "trials": trials, "candidates": candidates,
                                   "target": list(FAIL_SHARE), "in_target": bool(inside)})
    return chosen


# Critics with a graded score also get an operating point chosen on val (reported beside their own decision):
# the planner's b_sim / b_vp / VPTwin accept only a pass on every substage, which is a threshold no one chose.
TUNED = ("b_sim", "b_vp", "vptwin")


def _f1_best(rows: list[dict], score, values=None) -> tuple[float, dict]:
    """The threshold t (among `values`, default the candidates' own scores) at which accepting `score(row) >= t`
    has the best val F1 (ties: the larger t, the more precise), with every t's figures."""
    got = [r for r in rows if score(r) is not None]
    values = sorted(values if values is not None else {score(r) for r in got})
    table = {f"{t:g}": confusion_scores([(score(r) >= t - 1e-9, r["real_success"]) for r in got]) for t in values}
    best = max(values, key=lambda t: (table[f"{t:g}"]["f1"] or 0.0, t))
    return best, table


def choose_thresholds(work: Path, family: str, gap: float, split: str = "val", seeds: int = 10) -> dict[str, float]:
    """From the val rows only: the bank vote's m (at least m of `seeds` seeds succeed in the twin) and the score
    threshold of each graded critic (TUNED), each the F1-best; written to choices.json with every value's val
    figures."""
    _refuse_test(split, "a critic threshold")
    rows = [r for r in read_rows(work, "val") if not r["undecided"] and r["real_success"] is not None]
    if not rows:
        raise VPTwinError(f"{work}/val: no judged val candidates yet (vptwin critic run --split val first)")
    if any(r["family"] != family or float(r["gap"]) != gap for r in rows):
        raise VPTwinError(f"{work}: its rows are not {family} at gap {gap:g}")
    m, table = _f1_best(rows, lambda r: round(r["score_bank-vote"] * r["bank_seeds"]), range(1, seeds + 1))
    _write_choice(work, "bank_vote_m", {"value": int(m), "val": table, "candidates": len(rows), "seeds": seeds})
    chosen = {"bank-vote": float(m)}
    tuned = {}
    for critic in TUNED:
        t, table = _f1_best(rows, lambda r, c=critic: r[f"score_{c}"])
        tuned[critic] = {"value": t, "val": table}
        chosen[critic] = t
    _write_choice(work, "score_thresholds", {"critics": tuned, "candidates": len(rows)})
    return chosen


def read_rows(work: Path, split: str) -> list[dict]:
    """Every finished trial's candidate rows of `split` in the work folder, in trial order."""
    folder = work / split
    rows = []
    for path in sorted(folder.glob("critic-*.json")) if folder.is_dir() else []:
        doc = read_json(path, "trial rows file; delete it to run that trial again")
        if not isinstance(doc.get("rows"), list):
            raise VPTwinError(f"{path}: no rows; delete it to run that trial again")
        rows += doc["rows"]
    return rows


def _build_record(cfg: CriticRunConfig, spread: float, model_id: str, checkpoint: str) -> dict:
    """What build.json records of a run (the keys every earlier build.json has: val and test compare them)."""
    return {"family": cfg.family, "gap": cfg.gap, "predictor": model_id, "checkpoint_sha256": checkpoint,
            "demos": sorted(p.name for p in cfg.demos_dir.glob("*.mcap")), "spread": spread, "seeds": cfg.seeds,
            "size": cfg.size, "candidates": cfg.candidates}


def _checkpoint_hash(predictor: str) -> str:
    from vptwin_rt.predictor import checkpoint as ckpt  # lazy: torch

    path = Path(predictor) / ckpt.weights_file(2)
    if not path.is_file():
        raise VPTwinError(f"--predictor {predictor}: no stage-2 weights ({path.name}); train it first")
    return file_sha256(path)


def run_split(cfg: CriticRunConfig, backend=None, predictor=None, echo=print, progress: bool = True) -> list[dict]:
    """Every trial of the split (resuming: a trial whose rows are on disk is skipped), then all the rows.

    `backend` (default: the one `cfg.vlm` asks for) proposes and judges; `predictor` (default: the --predictor
    checkpoint on --device, or with --reference-predictor the reference predictor it names) is what b_vp judges
    with. The device is how the predictor runs, not what the work folder holds: it stays out of build.json, and
    the rows and logs of a run off the CPU name it (`predictor_device`)."""
    resolve_device(cfg.device)  # a GPU that is not there: one line before anything is read or written
    if cfg.threads is not None:
        import torch

        torch.set_num_threads(cfg.threads)
    if predictor is None and cfg.reference_predictor:
        predictor = load_predictor(cfg.predictor, device=cfg.device)
    _check(cfg, cfg.seeds, cfg.spread)
    work = cfg.work_dir
    choices = read_choices(work)
    spread = cfg.spread if cfg.spread is not None else choices.get("spread", {}).get("value")
    if spread is None:
        raise VPTwinError(f"{work}: no pool spread chosen yet; run `vptwin critic spread` on val first (or "
                          "give --spread for a val run)")
    if cfg.split == "test":
        missing = [k for k in ("spread", "bank_vote_m") if k not in choices]
        if missing or cfg.spread is not None and cfg.spread != choices["spread"]["value"]:
            raise VPTwinError(f"{work}: the test trials run once, with the val choices; "
                              + (f"choose {' and '.join(missing)} on val first" if missing
                                 else "--spread differs from the val-chosen one"))
    if predictor is None:
        if cfg.predictor is None:
            raise VPTwinError("--predictor is required: the failure-aware VPTwin-Core checkpoint b_vp judges with")
        check_checkpoint(cfg.predictor, cfg.family)
        predictor = load_judge_predictor(cfg.predictor, device=cfg.device)
    checkpoint = _checkpoint_hash(cfg.checkpoint) if cfg.checkpoint else predictor.model_id
    backend, kin = _backend(spread, backend, cfg.vlm)
    build = _build_record(cfg, spread, predictor.model_id, checkpoint)
    build_path = work / "build.json"
    if build_path.is_file():
        before = read_json(build_path, "build record")
        differs = [k for k in build if before.get(k) != build[k]]
        if differs:
            raise VPTwinError(f"{build_path}: this run's {', '.join(differs)} differ from the earlier run's in this "
                              "work folder (val and test must share one model build); use another --work")
    else:
        work.mkdir(parents=True, exist_ok=True)
        atomic_write_text(build_path, json.dumps({**build, "code_version": code_version(),
                                                  "packages": package_versions()}, indent=1) + "\n")
    note, strips = _note(cfg.demos_dir, cfg.family)
    folder = work / cfg.split
    folder.mkdir(parents=True, exist_ok=True)
    every = protocol.trials(cfg.family, cfg.split, cfg.trials)
    todo = [t for t in every if not (folder / f"{t.trial_id}.json").is_file()]
    if len(todo) < len(every):
        echo(f"{cfg.split}: {len(every) - len(todo)} trials done before, {len(todo)} to run")
    bar = progress_bar(total=len(todo) * cfg.candidates, desc=f"critic {cfg.family} g{cfg.gap:g} {cfg.split}",
                       unit="cand", disable=not progress)
    versions = package_versions()
    ran = recorded_of(predictor, prefix="predictor_")  # empty on the CPU: its rows and logs keep their bytes
    try:
        for trial in todo:
            provenance = {"experiment": "critic", "gap": f"{cfg.gap:g}", "spread": f"{spread:g}",
                          "predictor": predictor.model_id, "backend": backend.backend_id, **ran}
            try:
                setup = P.setup_trial(trial, cfg.size, cfg.gap, backend, work / "twins")
            except VPTwinError as exc:  # a VLM that gave up on RECONSTRUCT: the trial is undecided, the batch goes on
                calls = vlm_records(backend, trial.trial_id, T0_NS)
                if not calls:
                    raise
                P.write_undecided(folder / f"{trial.trial_id}-c0.mcap", trial, str(exc), calls, provenance,
                                  cfg.size, cfg.gap)
                rows = [_base_row(cfg, trial, c, str(exc), versions, ran) for c in range(cfg.candidates)]
                atomic_write_text(folder / f"{trial.trial_id}.json", json.dumps({"rows": rows}, indent=1) + "\n")
                bar.update(cfg.candidates)
                continue
            pool = P.build_candidates(setup, backend, predictor, note, strips, cfg.candidates, cfg.seeds, cfg.size,
                                      work / "twins", kin, progress=lambda: bar.update(1))
            rows = []
            for cand in pool:
                path = folder / f"{trial.trial_id}-c{cand.index}.mcap"
                outcome = P.run_real(setup, cand, cfg.size, cfg.gap, path, backend.backend_id, provenance)
                rows.append(_row(cfg, setup, cand, outcome, versions, ran))
            atomic_write_text(folder / f"{trial.trial_id}.json", json.dumps({"rows": rows}, indent=1) + "\n")
    finally:
        bar.close()
    return read_rows(work, cfg.split)


def _base_row(cfg: CriticRunConfig, t: protocol.Trial, candidate: int, undecided: str, versions: dict[str, str],
              ran: dict[str, str]) -> dict:
    return {"family": t.family, "gap": cfg.gap, "split": t.split, "trial": t.trial_id, "trial_seed": t.seed,
            "placement": t.placement, "variant": t.variant, "slot": "", "perception_gap_mm": None,
            "candidate": candidate, "real_success": None, "real_failure_mode": "", "undecided": undecided,
            "bank_seeds": 0, "bank_successes": 0, **{f"{k}_{name}": None for name in P.CRITICS
                                                     for k in ("decision", "score")},
            "vptwin_feedback": "", "code_version": code_version(), **{f"pkg_{k}": v for k, v in versions.items()},
            **ran}


def _row(cfg: CriticRunConfig, setup: P.TrialSetup, cand: P.Candidate, outcome, versions: dict[str, str],
         ran: dict[str, str]) -> dict:
    row = _base_row(cfg, setup.trial, cand.index, cand.undecided, versions, ran)
    row.update({"slot": setup.slot, "perception_gap_mm": round(setup.perception_gap_mm, 3),
                "bank_seeds": len(cand.bank), "bank_successes": int(sum(cand.bank))})
    if outcome is not None:
        row.update({"real_success": bool(outcome.success), "real_failure_mode": outcome.failure_mode})
    for name, (decision, score) in cand.decisions().items():
        row[f"decision_{name}"] = decision
        row[f"score_{name}"] = None if score is None else round(float(score), 6)
    first = next((a.verdict for a in cand.substages if not a.verdict.passed), None)
    row["vptwin_feedback"] = first.feedback if first is not None else ""
    return row

