"""`vptwin bench`: the paper's video-prediction protocol on the proxy-real world as one resumable pipeline.

record -> rollouts (measured-catalog: every family; vlm-authored: the paper's four) -> failures -> train
(per family one stage 1; per setting VPTwin-Core `--context sim` and the action-only baseline `--context
none` from it, same budget) -> replay of the test split (vptwin, iws, copy-last, sim-seed0) -> ablation
replays (context count k, fail-context, 10 -> 3 and 3 -> 3, failmix vs success-only on failure episodes)
-> eval -> report. Every step is a `vptwin ...` command run in this process (the same verbs a user types);
the bench only decides which to run, on which episodes, and when a step is already done (`cache`).

Paths of every artifact are spelled once, in `Layout`; file names come from `schemas.artifacts`.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from schemas.artifacts import bank_path, failure_path, is_derived
from vptwin_rt.bench.cache import Cache, Item, Stamp, step_key
from vptwin_rt.bench.plan import ABLATION_EVAL_SEEDS, CONTROL_SEEDS, Scale
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import atomic_write_text, content_key
from vptwin_rt.predictor import checkpoint as ckpt
from vptwin_rt.predictor.config import make_config
from vptwin_rt.provenance import code_version

FAILED_POOL = "failed"  # `vptwin replay --context-seeds failed`: each bank's failed rollouts


@dataclass(frozen=True)
class Layout:
    """Where each artifact of a bench run lives, under its --out folder."""

    root: Path

    @property
    def real(self) -> Path:
        return self.root / "real"  # episode logs; their rollout banks lie next to them

    @property
    def failures(self) -> Path:
        return self.root / "failures"

    def model(self, family: str, setting: str | None, name: str) -> Path:
        return self.root / "models" / family / (setting or "") / name

    def predictions(self, setting: str) -> Path:
        return self.root / "predictions" / setting

    @property
    def trials(self) -> Path:
        return self.root / "trials"

    @property
    def db(self) -> Path:
        return self.root / "metrics.duckdb"

    @property
    def report(self) -> Path:
        return self.root / "report"

    @property
    def steps_file(self) -> Path:
        return self.root / "bench_steps.json"  # the steps' commands and wall times, read by the report

    @property
    def recording(self) -> Path:
        return self.root / "bench.rrd"

    @property
    def latents(self) -> Path:
        return self.root / "latents"  # clips encoded by each family's stage 1, shared by its models and replays


@dataclass
class Step:
    """One `vptwin` command of the pipeline.

    Plain steps: `inputs()` gives the content hashes the key covers, `argv(None)` the command, `outputs()` the
    files it wrote. Per-episode steps: `items()` gives {item id: (its inputs, its output finder)}; `argv(ids)`
    is the command for those items only, so a changed episode redoes its own item and nothing else.
    """

    id: str
    title: str
    params: dict
    argv: Callable[[list[str] | None], list[str]]
    inputs: Callable[[], dict[str, str]] = lambda: {}
    outputs: Callable[[], list[Path]] = lambda: []
    items: Callable[[], dict[str, tuple[dict[str, str], Callable[[], list[Path]]]]] | None = None
    source: bool = False  # outputs are the bench's data (recorded logs): a changed one feeds later steps
    model_step: str | None = None  # per-episode replays: the training step whose key enters every item's key
    needs: tuple[str, ...] = ()  # the steps whose keys `inputs` reads (with --jobs: it starts after them)
    concurrent: bool = False  # may run in a subprocess beside its neighbours (`--jobs`; training, planning)
    # Training: the steps an interrupted run of it left to go on from (`--resume`; 0: start afresh)
    resumable: Callable[[], int] | None = None


@dataclass
class StepReport:
    number: int
    id: str
    title: str
    command: str
    status: str  # "cached" | "ran" | "empty" | "planned"
    seconds: float  # wall time of the step's last real run (from its stamp when cached)
    redone: int | None = None  # per-episode steps: items run this time
    items: int | None = None
    share: float | None = None  # its share of the run's wall time when it ran beside others (see Stamp.share)
    code: str = ""  # the code version that made its outputs (Stamp.code)

    def to_json(self) -> dict:
        return {"number": self.number, "id": self.id, "title": self.title, "command": self.command,
                "seconds": round(self.seconds, 1), "share": round(self.seconds if self.share is None else
                                                                  self.share, 1), "items": self.items,
                "code": self.code}


@dataclass
class BenchResult:
    steps: list[StepReport] = field(default_factory=list)
    seconds: float = 0.0


def _shown(path: Path) -> str:
    """A path as the commands spell it: relative to the working directory (the bench's output folder)."""
    text = os.path.relpath(path)
    return text if not text.startswith("../..") else str(path)


class Bench:
    """The pipeline of one scale into one output folder (see module doc)."""

    def __init__(self, scale: Scale, out: Path, *, planner_trials: int = 0, recording: bool = False,
                 echo: Callable[[str], None] = print, call: Callable[[list[str]], int] | None = None,
                 threads: int | None = None, jobs: int = 1,
                 spawn: Callable[[list[str], Path], subprocess.Popen] | None = None) -> None:
        out = Path(out).absolute()  # the steps run with this as the working directory (see run)
        self.scale, self.layout, self.echo = scale, Layout(out), echo
        self.jobs = jobs  # training steps run this many at a time, each in its own process
        # torch threads (`train --threads`) of a step that runs alone, and of one of `jobs` concurrent ones
        self.threads = threads or os.cpu_count() or 1
        self.job_threads = threads or max(1, (os.cpu_count() or 1) // jobs)
        self.call = call  # runs one `vptwin` argv and returns its exit code (default: the CLI, in process)
        self.spawn = spawn or _spawn  # starts one `vptwin` argv as a process writing to a log (--jobs)
        self.planner_trials, self.recording = planner_trials, recording
        self.cache = Cache(Path(out))
        self.keys: dict[str, str] = {}  # step id -> key, as the steps are reached
        self._meta: dict[tuple[str, str], object] = {}

    # -- what is on disk -------------------------------------------------------------------------------------
    def meta(self, path: Path):
        from replay import open_log

        sha = self.cache.sha256(path) or ""
        key = (str(path), sha)
        if key not in self._meta:
            with open_log(path) as log:
                self._meta[key] = log.meta
        return self._meta[key]

    def episodes(self, family: str | None = None) -> list[Path]:
        from replay import expand_logs

        if not self.layout.real.is_dir():
            return []
        logs = [p for p in expand_logs([self.layout.real]) if not is_derived(p) and p.parent == self.layout.real]
        return [p for p in logs if family is None or self.meta(p).family == family]

    def banks(self, family: str, setting: str, split: str | None) -> list[Path]:
        """The family's rollout banks of `setting` whose split is `split` (VLM-rejected banks have none)."""
        found = [bank_path(p, setting) for p in self.episodes(family)]
        return [b for b in found if b.is_file() and (split is None or self.meta(b).split == split)]

    def failure_logs(self, family: str, split: str) -> list[Path]:
        from replay import expand_logs

        if not self.layout.failures.is_dir():
            return []
        return [p for p in expand_logs([self.layout.failures])
                if not p.name.endswith(".partial") and self.meta(p).family == family and self.meta(p).split == split]

    def failed_seeds(self, bank: Path) -> list[int]:
        from vptwin_rt.twin.bank import failed_seeds

        return failed_seeds(self.meta(bank), bank) or []

    # -- the steps ---------------------------------------------------------------------------------------------
    def steps(self) -> list[Step]:
        s, L = self.scale, self.layout
        steps: list[Step] = []
        for family in s.families:
            steps.append(self._record(family))
        for setting in s.settings:
            steps.append(self._rollouts(setting))
        if s.failure_families:
            steps.append(self._failures())
        for family in s.families:
            steps += self._training(family)
        for setting in s.settings:
            for family in s.families_of(setting):
                steps += self._main_replays(family, setting)
        for setting in s.settings:
            for family in s.families_of(setting):
                if family in s.ablation_families:
                    steps += self._ablation_replays(family, setting)
                steps += self._fail_context_replays(family, setting)
        if self.planner_trials:
            steps += self._planning()
        steps.append(self._eval())
        steps.append(self._report())
        if self.recording:
            setting = s.settings[0]
            steps.append(Step("view", "save a Rerun recording of the test episodes and their predictions",
                              {"step": "view"}, lambda _: ["view", _shown(L.predictions(setting)), "--save",
                                                           _shown(L.recording)],
                              inputs=lambda: {"eval": self.keys["eval"]}, outputs=lambda: [L.recording]))
        return steps

    def _record(self, family: str) -> Step:
        s, L = self.scale, self.layout
        argv = ["record", "--family", family, "--episodes", str(s.attempts_of(family)), "--size", str(s.size),
                "--seed", "0", "--out", _shown(L.real)]
        return Step(f"record/{family}", f"record {family} trials from the proxy-real world", {"argv": argv[:-1]},
                    lambda _: argv, outputs=lambda: self.episodes(family), source=True)

    def _rollouts(self, setting: str) -> Step:
        s = self.scale
        families = s.families_of(setting)

        def items():
            return {p.name: ({"log": self.cache.sha256(p)}, lambda p=p: [bank_path(p, setting)])
                    for f in families for p in self.episodes(f)}

        def argv(ids):
            logs = [_shown(self.layout.real / i) for i in (ids if ids is not None else items())]
            return ["rollouts", *logs, "--setting", setting, "--seeds", str(s.seeds), "--overwrite"]

        return Step(f"rollouts/{setting}", f"build the {setting} rollout banks ({', '.join(families)})",
                    {"setting": setting, "seeds": s.seeds}, argv, items=items)

    def _failures(self) -> Step:
        from vptwin_rt.twin.failures import MODE_FAMILIES, MODES

        s, L = self.scale, self.layout

        def modes_of(family: str) -> list[str]:
            return [m for m in (s.failure_modes or MODES) if MODE_FAMILIES[m] == family]

        def items():
            # every file the episode's modes can make (stamps hash the ones that exist; an interrupted run's
            # episode counts as made only when all of them are there)
            return {p.name: ({"log": self.cache.sha256(p)},
                             lambda p=p, f=f: [failure_path(L.failures, p, m) for m in modes_of(f)])
                    for f in s.failure_families if f in s.families for p in self.episodes(f)}

        def argv(ids):
            logs = [_shown(L.real / i) for i in (ids if ids is not None else items())]
            modes = ["--modes", ",".join(s.failure_modes)] if s.failure_modes else []
            return ["failures", *logs, "--out", _shown(L.failures), "--setting", s.failmix_setting,
                    "--attempts", str(s.failure_attempts), *modes, "--overwrite"]

        return Step("failures", f"synthesize counterfactual failures ({', '.join(s.failure_families)})",
                    {"setting": s.failmix_setting, "attempts": s.failure_attempts, "modes": s.failure_modes}, argv,
                    items=items)

    def _train(self, step_id: str, title: str, family: str, out: Path, logs: Callable[[], list[Path]],
               extra: list[str], needs: list[str]) -> Step:
        s = self.scale

        # How it runs, not what it computes: the latent cache and the thread count stay out of the step's key.
        how = ["--threads", str(self.job_threads)]
        how += ["--latent-cache", _shown(self.layout.latents)] if "--stage1" in extra else []

        def argv(_):
            return ["train", "--family", family, "--logs", *map(_shown, logs()), "--out", _shown(out),
                    "--config", s.config, *extra, *how]

        def inputs():
            return {**self.cache.hashes(logs()), **{n: self.keys[n] for n in needs}}

        def resumable() -> int:
            stage, steps = int(extra[extra.index("--stage") + 1]), int(extra[extra.index("--steps") + 1])
            if stage == 2:  # on the stage 1 it started from (train refuses to resume on another)
                source, here = (Path(extra[extra.index("--stage1") + 1]) / ckpt.weights_file(1),
                                out / ckpt.weights_file(1))
                if not here.is_file() or self.cache.sha256(source) != self.cache.sha256(here):
                    return 0
            return ckpt.resumable_steps(out, stage, steps)

        # The config's fields, not just its name: a changed default of the size retrains what it shaped
        config = make_config(s.config).to_dict()
        return Step(step_id, title, {"family": family, "config": config, "extra": extra}, argv, inputs=inputs,
                    outputs=lambda: sorted(p for p in out.iterdir() if p.is_file()) if out.is_dir() else [],
                    needs=tuple(needs), concurrent=True, resumable=resumable)

    def _training(self, family: str) -> list[Step]:
        s, L = self.scale, self.layout
        core = L.model(family, None, "core")
        steps = [self._train(f"train/{family}/stage1", f"train stage 1 of {family} (encoder + consistency decoder)",
                             family, core, lambda: [p for p in self.episodes(family) if self.meta(p).split == "train"],
                             ["--stage", "1", "--steps", str(s.stage1_steps), "--image-size", str(s.size),
                              "--seed", "0"], [])]
        stage1 = steps[0].id
        for setting in s.settings:
            if family not in s.families_of(setting):
                continue
            def train_banks(st=setting):
                return self.banks(family, st, "train")

            for model, context in (("vptwin", "sim"), ("iws", "none")):
                for seed in s.train_seeds_of(family, setting):
                    label = "VPTwin-Core" if context == "sim" else "the action-only baseline (IWS)"
                    steps.append(self._train(
                        f"train/{family}/{setting}/{model}-s{seed}",
                        f"train stage 2 of {label}, {family}, {setting}, training seed {seed}", family,
                        L.model(family, setting, f"{model}-s{seed}"), train_banks,
                        ["--stage", "2", "--context", context, "--stage1", _shown(core), "--steps",
                         str(s.stage2_steps), "--seed", str(seed)], [stage1]))
            if family in s.ablation_families and setting == s.settings[0] and s.seeds >= len(CONTROL_SEEDS):
                steps.append(self._train(
                    f"train/{family}/{setting}/vptwin3slot-s0",
                    f"train stage 2 of VPTwin-Core with 3 conditioning slots (the 3 -> 3 control), {family}",
                    family, L.model(family, setting, "vptwin3slot-s0"), train_banks,
                    ["--stage", "2", "--context", "sim", "--context-slots", str(len(CONTROL_SEEDS)), "--stage1",
                     _shown(core), "--steps", str(s.stage2_steps), "--seed", "0"], [stage1]))
            if family in s.failure_families and setting == s.failmix_setting:
                steps.append(self._train(
                    f"train/{family}/{setting}/failmix-s0",
                    f"train stage 2 of VPTwin-Core on successes + failures (failmix), {family}", family,
                    L.model(family, setting, "failmix-s0"),
                    lambda st=setting: self.banks(family, st, "train") + self.failure_logs(family, "train"),
                    ["--stage", "2", "--context", "sim", "--failmix", "--stage1", _shown(core), "--steps",
                     str(s.stage2_steps), "--seed", "0"], [stage1]))  # the failure logs' own hashes, not the
                #   failures step's key: a test episode's new failure leaves this model alone
        return steps

    def _replay(self, step_id: str, title: str, setting: str, sources: Callable[[], list[Path]], name: str,
                predictor: str, model_step: str | None, options: list[str]) -> Step:
        out = self.layout.predictions(setting)

        def items():
            from schemas.artifacts import prediction_path

            result = {}
            for p in sources():
                episode = self.meta(p).source_episode if self.meta(p).outcome != "failure" else ""
                episode = episode or self.meta(p).episode_id
                result[p.name] = ({"source": self.cache.sha256(p)}, lambda e=episode: [prediction_path(out, e, name)])
            return result

        def argv(ids):
            by_name = {p.name: p for p in sources()}
            chosen = [by_name[i] for i in (ids if ids is not None else by_name)]
            cache = ["--latent-cache", _shown(self.layout.latents)] if model_step else []  # changes no frame
            return ["replay", *map(_shown, chosen), "--predictor", predictor, "--name", name, "--out", _shown(out),
                    *options, *cache, "--overwrite"]

        params = {"name": name, "predictor": predictor, "options": options, "setting": setting}
        return Step(step_id, title, params, argv, items=items, model_step=model_step)

    def _model(self, family: str, setting: str, name: str) -> tuple[str, str]:
        """(checkpoint dir, training step id) of a trained model."""
        return _shown(self.layout.model(family, setting, name)), f"train/{family}/{setting}/{name}"

    def _main_replays(self, family: str, setting: str) -> list[Step]:
        s = self.scale
        def test():
            return self.banks(family, setting, "test")

        common = ["--setting", setting, "--split", "test"]
        steps = []
        for model in ("vptwin", "iws"):
            for seed in s.train_seeds_of(family, setting):
                name = model if seed == 0 else f"{model}-s{seed}"
                ckpt, train = self._model(family, setting, f"{model}-s{seed}")
                steps.append(self._replay(f"replay/{setting}/{family}/{name}",
                                          f"replay the {family} test episodes ({setting}) through {name}",
                                          setting, test, name, ckpt, train, [*common, "--model", model]))
        for name in ("copy-last", "sim-seed0"):
            steps.append(self._replay(f"replay/{setting}/{family}/{name}",
                                      f"replay the {family} test episodes ({setting}) through {name}", setting,
                                      test, name, name, None, common))
        return steps

    def _fail_context_replays(self, family: str, setting: str) -> list[Step]:
        """The fail-context ablation (tab:fail_k_548) on every family, not only the ablation ones: it needs test
        banks holding failed rollouts, which the ablation families' may not have, and costs only replays."""
        s = self.scale
        common = ["--setting", setting, "--split", "test", "--model", "vptwin"]
        ckpt, train = self._model(family, setting, "vptwin-s0")
        steps = []
        for k in s.fail_ks:
            name = f"vptwin-fail-k{k}"
            steps.append(self._replay(
                f"replay/{setting}/{family}/{name}",
                f"fail-context ablation: {family} ({setting}), the {k} lowest-index failed rollouts", setting,
                lambda k=k: [b for b in self.banks(family, setting, "test") if len(self.failed_seeds(b)) >= k],
                name, ckpt, train,
                [*common, "--context-k", str(k), "--context-seeds", FAILED_POOL, "--context-label", "fail"]))
        return steps

    def _ablation_replays(self, family: str, setting: str) -> list[Step]:
        s = self.scale
        def test():
            return self.banks(family, setting, "test")

        common = ["--setting", setting, "--split", "test", "--model", "vptwin"]
        ckpt, train = self._model(family, setting, "vptwin-s0")
        steps = []
        for k in (s.context_ks[:-1] if setting in s.ablation_settings else ()):  # the largest k: the main run
            for seed in (ABLATION_EVAL_SEEDS if k > 0 else (0,)):
                name = f"vptwin-k{k}-e{seed}"
                steps.append(self._replay(f"replay/{setting}/{family}/{name}",
                                          f"context-count ablation: {family} ({setting}), k={k}, evaluation seed "
                                          f"{seed}", setting, test, name, ckpt, train,
                                          [*common, "--context-k", str(k), "--seed", str(seed)]))
        controls = ",".join(map(str, CONTROL_SEEDS))
        if setting == s.settings[0] and s.seeds >= len(CONTROL_SEEDS):
            steps.append(self._replay(f"replay/{setting}/{family}/vptwin-10to3",
                                      f"10 -> 3 control: {family}, seeds {controls} shown to the 10-slot model",
                                      setting, test, "vptwin-10to3", ckpt, train,
                                      [*common, "--context-k", "3", "--context-seeds", controls,
                                       "--context-label", "first3"]))
            ckpt3, train3 = self._model(family, setting, "vptwin3slot-s0")
            steps.append(self._replay(f"replay/{setting}/{family}/vptwin3slot-3to3",
                                      f"3 -> 3 control: {family}, seeds {controls} shown to the 3-slot model",
                                      setting, test, "vptwin3slot-3to3", ckpt3, train3,
                                      ["--setting", setting, "--split", "test", "--model", "vptwin-3slot",
                                       "--context-k", "3", "--context-seeds", controls, "--context-label",
                                       "first3"]))
        if family in s.failure_families and setting == s.failmix_setting:
            def failures():
                return self.failure_logs(family, "test")

            ckpt_fm, train_fm = self._model(family, setting, "failmix-s0")
            for start in ("first", "perturbed"):
                for model, (c, t) in (("failmix", (ckpt_fm, train_fm)), ("vptwin", (ckpt, train))):
                    name = f"{model}-failure-{start}"
                    who = "failmix" if model == "failmix" else "success-only VPTwin-Core"
                    steps.append(self._replay(f"replay/{setting}/{family}/{name}",
                                              f"failure episodes of {family} through {who}, from the {start} frame",
                                              setting, failures, name, c, t,
                                              ["--split", "test", "--model", model, "--start", start]))
        return steps

    def _planning(self) -> list[Step]:
        """Critic-mode trials (tab:real_critic) on each planning family of the scale: the staged VPTwin planner
        judging with the failure-aware model (failmix, where the scale trains one), the SIMPACT-style sim-only
        planner, and the open-loop policy trained on the family's train split (no decision to judge)."""
        s, L = self.scale, self.layout
        from schemas.records import PLANNING_FAMILIES

        steps = []
        for family in (f for f in s.families if f in PLANNING_FAMILIES):
            if family in s.failure_families:
                ckpt, train = self._model(family, s.failmix_setting, "failmix-s0")
            else:
                ckpt, train = self._model(family, s.settings[0], "vptwin-s0")
            common = ["--family", family, "--trials", str(self.planner_trials), "--size", str(s.size), "--seed", "0"]
            threads = ["--threads", str(self.threads)]  # how it runs, not what it computes (out of the key)
            for planner in ("vptwin", "sim-only"):
                # VPTwin derives its motion note from the recorded demos and judges with the trained model;
                # the SIMPACT-style baseline gets neither
                learned = ["--demos", _shown(L.real), "--predictor", ckpt] if planner == "vptwin" else []
                out = L.trials / family / planner
                argv = ["plan", *common, "--critic", "--planner", planner, *learned, "--seeds", str(s.seeds),
                        "--out", _shown(out), "--overwrite"]
                inputs = (lambda t=train, f=family: {"model": self.keys[t], **self.cache.hashes(self.episodes(f))}) \
                    if planner == "vptwin" else (lambda: {})
                # a planner keeps about one core busy (the simulation is single-threaded): with --jobs they run
                # side by side, each on its share of torch threads
                steps.append(Step(f"plan/{family}/{planner}", f"plan {self.planner_trials} {family} trials with the "
                                  f"{planner} planner in critic mode (execute even when rejected)", {"argv": argv},
                                  lambda _, a=argv + threads: a, inputs=inputs,
                                  outputs=lambda o=out: sorted(o.glob("*.mcap")) if o.is_dir() else [],
                                  needs=(train,) if planner == "vptwin" else (), concurrent=True))
            steps += self._policy_steps(family, common, threads)
        return steps

    def _policy_steps(self, family: str, common: list[str], threads: list[str]) -> list[Step]:
        """The open-loop policy baseline (the paper's pi0.5 row): trained on the family's train split, then run
        without verification."""
        L = self.layout
        policy, out = L.root / "policies" / family, L.trials / family / "open-loop"

        def train_logs() -> list[Path]:
            return [p for p in self.episodes(family) if self.meta(p).split == "train"]

        def train_argv(_) -> list[str]:  # --threads: how it runs, not what it computes (out of the key)
            return ["train-policy", "--family", family, "--logs", *map(_shown, train_logs()), "--out",
                    _shown(policy), "--steps", str(self.scale.policy_steps), "--threads", str(self.threads)]

        plan = ["plan", *common, "--planner", "open-loop", "--policy", _shown(policy), "--out", _shown(out),
                "--overwrite"]
        return [Step(f"train-policy/{family}", f"train the open-loop policy baseline on {family}'s train split",
                     {"family": family, "steps": self.scale.policy_steps}, train_argv,
                     inputs=lambda: self.cache.hashes(train_logs()),
                     outputs=lambda: sorted(p for p in policy.iterdir() if p.is_file()) if policy.is_dir() else [],
                     concurrent=True),
                Step(f"plan/{family}/open-loop", f"run {self.planner_trials} {family} trials of the open-loop policy "
                     "(no verification)", {"argv": plan}, lambda _: plan + threads,
                     inputs=lambda: {"policy": self.keys[f"train-policy/{family}"]},
                     outputs=lambda: sorted(out.glob("*.mcap")) if out.is_dir() else [],
                     needs=(f"train-policy/{family}",), concurrent=True)]

    def _eval(self) -> Step:
        s, L = self.scale, self.layout

        def scored() -> list[Path]:
            paths = []
            for step_id in self.keys:
                if step_id.startswith(("replay/", "plan/")):
                    stamp = self.cache.read(step_id)
                    for item in (stamp.items.values() if stamp else []):
                        paths += [self.layout.root / n for n in item.outputs]
                    paths += [self.layout.root / n for n in (stamp.outputs if stamp else {})]
            return paths

        targets = [L.root / "predictions"] + ([L.trials] if self.planner_trials else [])
        argv = ["eval", *map(_shown, targets), "--db", _shown(L.db), "--skip-unavailable", "--size",
                str(s.eval_size), *([] if s.fid_fvd else ["--no-fid-fvd"])]
        return Step("eval", "score every prediction (and planner critic) into DuckDB (LPIPS / FID / FVD skipped "
                    "unless their weights are installed)", {"argv": argv}, lambda _: argv,
                    inputs=lambda: self.cache.hashes(scored()), outputs=lambda: [L.db])

    def _report(self) -> Step:
        L = self.layout
        argv = ["report", "--db", _shown(L.db), "--out", _shown(L.report), "--steps", _shown(L.steps_file)]
        return Step("report", "write the report: the paper's tables, goal lines, step wall times, plots",
                    {"argv": argv}, lambda _: argv,
                    inputs=lambda: {"eval": self.keys["eval"], **self.cache.hashes([L.steps_file])},
                    outputs=lambda: sorted(p for p in L.report.iterdir() if p.is_file()) if L.report.is_dir() else [])

    # -- running -----------------------------------------------------------------------------------------------
    def run(self, dry_run: bool = False) -> BenchResult:
        from vptwin_rt.cli import main as cli_main

        main = self.call or cli_main
        started = time.monotonic()
        result = BenchResult()
        self.layout.root.mkdir(parents=True, exist_ok=True)
        # Every command runs in the output folder and names its files relative to it, so the commands, and the
        # keys made from them, are the same wherever the bench is started from.
        here = os.getcwd()
        os.chdir(self.layout.root)
        try:
            self.echo(f"(commands run in {self.layout.root})")
            steps = self.steps()
            number = 0
            while number < len(steps):
                step = steps[number]
                if step.concurrent and self.jobs > 1 and not dry_run:
                    block = number
                    while block < len(steps) and steps[block].concurrent:
                        block += 1
                    result.steps += self._run_concurrent(number + 1, len(steps), steps[number:block])
                    number = block
                    continue
                if step.id == "report" and not dry_run:
                    self._write_steps(result.steps)
                result.steps.append(self._run_step(number + 1, len(steps), step, main, dry_run))
                number += 1
        finally:
            os.chdir(here)
        result.seconds = time.monotonic() - started
        return result

    def _write_steps(self, reports: list[StepReport]) -> None:
        """The step list the report shows; left alone when unchanged (a cached run rewrites nothing)."""
        text = json.dumps([r.to_json() for r in reports], indent=1)
        path = self.layout.steps_file
        if not path.is_file() or path.read_text() != text:
            atomic_write_text(path, text)

    def _run_step(self, number: int, total: int, step: Step, main, dry_run: bool) -> StepReport:
        head = f"\n== [{number}/{total}] {step.title}"
        if dry_run:
            command = "vptwin " + shlex.join(self._dry_argv(step))
            self.echo(f"{head}\n$ {command}")
            return StepReport(number, step.id, step.title, command, "planned", 0.0)
        if step.items is None:
            return self._run_plain(number, head, step, main)
        return self._run_items(number, head, step, main)

    def _dry_argv(self, step: Step) -> list[str]:
        try:
            return step.argv(None) if step.items is None else step.argv([]) + ["<episodes>"]
        except KeyError:
            return [step.id, "<after the steps before it>"]

    def _run_plain(self, number: int, head: str, step: Step, main) -> StepReport:
        key, argv, cached = self._plain_start(number, head, step)
        if cached is not None:
            return cached
        seconds = self._call(main, argv, number)
        self.echo(f"   ({seconds:.1f} s)")
        return self._plain_finish(number, step, key, argv, seconds)

    def _plain_start(self, number: int, head: str, step: Step,
                     threads: int | None = None) -> tuple[str, list[str], StepReport | None]:
        """Print the step's command (run with `threads` torch threads when given); (key, argv, its report when
        it is already done)."""
        key = step_key(step.params, step.inputs())
        argv = step.argv(None) if threads is None else _with_threads(step.argv(None), threads)
        command = "vptwin " + shlex.join(argv)
        self.echo(f"{head}\n$ {command}")
        stamp = self.cache.read(step.id) if step.source else self.cache.done(step.id, key)
        if stamp is not None and stamp.key == key and (not step.source or all(
                (self.layout.root / n).is_file() for n in stamp.outputs)):
            self.keys[step.id] = key if not step.source else content_key(
                {"key": key, "outputs": self.cache.hashes(step.outputs())})
            self.echo("   cached")
            # the command that ran, beside its wall time (it may differ in how: --threads)
            return key, argv, StepReport(number, step.id, step.title, stamp.command or command, "cached",
                                         stamp.seconds, share=stamp.share, code=stamp.code)
        if step.resumable is not None:
            # A run of this step under this key was cut short: go on from its last checkpoint (training resumes
            # to the same weights as a run in one go), instead of training from the start again.
            done = self.cache.read_pending(step.id).get("items", {}).get("step") == key and step.resumable()
            if done:
                argv = [*argv, "--resume"]
                self.echo(f"   an interrupted run of this step left {done} steps: resuming from them")
            self.cache.write_pending(step.id, {"step": key})
        return key, argv, None

    def _plain_finish(self, number: int, step: Step, key: str, argv: list[str], seconds: float,
                      share: float | None = None) -> StepReport:
        command = "vptwin " + shlex.join(argv)
        outputs = self.cache.hashes(step.outputs())
        self.cache.write(Stamp(step.id, key, outputs, {}, seconds, command, share, code_version()))
        self.cache.clear_pending(step.id)
        self.keys[step.id] = content_key({"key": key, "outputs": outputs}) if step.source else key
        return StepReport(number, step.id, step.title, command, "ran", seconds, share=share, code=code_version())

    def _run_concurrent(self, first: int, total: int, block: list[Step]) -> list[StepReport]:
        """Run a block of concurrent steps up to `jobs` at a time, each in its own process whose output goes to
        `.bench/logs/<step>.log`; a step starts once the steps it needs are done, in the block's order. Each
        step's `share` of the wall time splits every interval equally among the steps running in it, so the
        shares of a block add up to the time it took. When a step fails no new one starts; the running ones
        finish (their work is kept), then the failure is raised."""
        reports: dict[int, StepReport] = {}
        failure: str | None = None
        pending = list(enumerate(block, start=first))
        running: dict[int, tuple[Step, str, list[str], subprocess.Popen, float, Path]] = {}
        shares: dict[int, float] = {}
        last = time.monotonic()
        try:
            while (pending and failure is None) or running:
                for number, step in list(pending if failure is None else []):
                    if len(running) >= self.jobs:
                        break
                    if any(n not in self.keys for n in step.needs):
                        continue
                    pending.remove((number, step))
                    # a step nothing else can run beside (stage 1, which every stage 2 needs) takes every core
                    alone = not running and not any(all(n in self.keys for n in o.needs) for _, o in pending)
                    key, argv, cached = self._plain_start(number, f"\n== [{number}/{total}] {step.title}", step,
                                                          self.threads if alone else self.job_threads)
                    if cached is not None:
                        reports[number] = cached
                        continue
                    log = self.cache.dir / "logs" / f"{step.id.replace('/', '__')}.log"
                    log.parent.mkdir(parents=True, exist_ok=True)
                    running[number] = (step, key, argv, self.spawn(argv, log), time.monotonic(), log)
                    shares[number] = 0.0
                    self.echo(f"   started beside {len(running) - 1} other step(s); output: {_shown(log)}")
                if not running:
                    if pending:  # cannot happen with needs inside the block or before it; a bug if it does
                        raise VPTwinError(f"bench step {pending[0][1].id}: waits for a step that never ran")
                    break
                time.sleep(0.2)
                now = time.monotonic()
                for number in running:
                    shares[number] += (now - last) / len(running)
                last = now
                for number, (step, key, argv, proc, began, log) in list(running.items()):
                    code = proc.poll()
                    if code is None:
                        continue
                    del running[number]
                    if code != 0:
                        tail = _last_line(log)
                        failure = failure or (f"step {number} (`vptwin {argv[0]}`) failed with exit code {code}"
                                              f"{': ' + tail if tail else ''} (its output: {_shown(log)})")
                        if running:
                            self.echo(f"\n{failure}; waiting for the {len(running)} running step(s) to finish")
                        continue
                    seconds = now - began
                    reports[number] = self._plain_finish(number, step, key, argv, seconds, shares[number])
                    self.echo(f"\n== [{number}/{total}] {step.title}: done ({seconds:.1f} s)")
        finally:  # an interrupt (or a bug) stops the children too
            for _step, _key, _argv, proc, _began, _log in running.values():
                proc.terminate()
                proc.wait()
        if failure is not None:
            raise VPTwinError(failure)
        return [reports[n] for n in sorted(reports)]

    def _run_items(self, number: int, head: str, step: Step, main) -> StepReport:
        items = step.items()
        extra = {"model": self.keys[step.model_step]} if step.model_step else {}
        keys = {i: step_key(step.params, {**inputs, **extra}) for i, (inputs, _) in items.items()}
        key = content_key({"params": step.params, "items": keys})
        full = "vptwin " + shlex.join(step.argv(list(items)))
        old = self.cache.read(step.id)
        stale = self.cache.stale_items(step.id, keys)
        recovered = self.cache.recover_pending(step.id, {i: keys[i] for i in stale},
                                               {i: items[i][1]() for i in stale})
        if recovered:  # finished by a run that was cut short: stamp them now, make only the rest
            made = {**(old.items if old is not None else {}), **recovered}
            old = Stamp(step.id, "", {}, made, old.seconds if old is not None else 0.0, full,
                        code=_versions(old.code if old is not None and old.items else None,
                                       self.cache.read_pending(step.id).get("code") or "unrecorded"))
            self.cache.write(old)
            stale = [i for i in stale if i not in recovered]
        if not items:
            self.echo(f"{head}\n$ {full}\n   no episodes for this step")
            self.cache.write(Stamp(step.id, key, {}, {}, 0.0, full, code=code_version()))
            self.keys[step.id] = key
            return StepReport(number, step.id, step.title, full, "empty", 0.0, 0, 0, code=code_version())
        if not stale and old is not None:
            self.cache.clear_pending(step.id)
            self.echo(f"{head}\n$ {full}\n   cached ({len(items)} episodes)")
            if old.key != key:  # items removed (an episode no longer exists): record the new set
                old = Stamp(step.id, key, {}, {i: old.items[i] for i in keys}, old.seconds, full, code=old.code)
                self.cache.write(old)
            self.keys[step.id] = key
            return StepReport(number, step.id, step.title, full, "cached", old.seconds, 0, len(items), code=old.code)
        argv = step.argv(stale)
        command = "vptwin " + shlex.join(argv)
        self.echo(f"{head}\n$ {command}")
        if recovered:
            self.echo(f"   {len(recovered)} episodes finished by an interrupted run are kept")
        self.cache.write_pending(step.id, {i: keys[i] for i in stale})
        seconds = self._call(main, argv, number)
        kept = {i: old.items[i] for i in keys if old is not None and i in old.items and i not in stale}
        code = _versions(old.code if kept else None, code_version())
        for i in stale:
            kept[i] = Item(keys[i], self.cache.hashes(items[i][1]()))
        self.cache.write(Stamp(step.id, key, {}, {i: kept[i] for i in keys}, seconds, full, code=code))
        self.cache.clear_pending(step.id)
        self.keys[step.id] = key
        self.echo(f"   ({seconds:.1f} s; {len(stale)} of {len(items)} episodes)")
        return StepReport(number, step.id, step.title, full, "ran", seconds, len(stale), len(items), code=code)

    @staticmethod
    def _call(main, argv: list[str], number: int) -> float:
        started = time.monotonic()
        code = main(argv)
        if code != 0:
            raise VPTwinError(f"step {number} (`vptwin {argv[0]}`) failed with exit code {code}")
        return time.monotonic() - started


def _versions(kept: str | None, now: str) -> str:
    """A per-episode step's code versions: `now`'s, and those of the episodes an earlier run made that it kept
    (`kept`: their stamp's versions; "" from before versions were recorded; None when it kept none)."""
    earlier = set() if kept is None else {v.strip() for v in kept.split(",")} if kept else {"unrecorded"}
    return ", ".join(sorted(earlier | {now}))


def _spawn(argv: list[str], log: Path) -> subprocess.Popen:
    """`vptwin <argv>` as a child process of this Python, in the working directory, writing to `log`."""
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "vptwin_rt.cli", *argv], stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def _with_threads(argv: list[str], threads: int) -> list[str]:
    """`argv` with its `--threads` value set to `threads` (unchanged when it has none)."""
    if "--threads" not in argv:
        return argv
    at = argv.index("--threads") + 1
    return [*argv[:at], str(threads), *argv[at + 1:]]


def _last_line(log: Path) -> str:
    """The last non-empty line of a step's log (the CLI's one-line error, when it failed cleanly)."""
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""


def check_config(scale: Scale, echo: Callable[[str], None] = print) -> dict:
    """`--dry-run`: the scale's predictor config at its frame size, checked by one training step per stage on
    synthetic episodes (shapes, parameter counts, seconds per step), without any recorded data."""
    import tempfile

    import torch

    from vptwin_rt.predictor.model import VPTwinCore
    from vptwin_rt.predictor.synthetic import synthetic_episodes
    from vptwin_rt.predictor.training import train_stage1, train_stage2

    config = make_config(scale.config, image_size=scale.size, checkpoint_every=10**9)
    if config.image_size % 2 ** config.latent_downsample:
        raise VPTwinError(f"scale {scale.name}: {scale.size} px is not divisible by {2 ** config.latent_downsample}")
    model = VPTwinCore(config, with_dynamics=True)
    n_params = sum(p.numel() for p in model.parameters())
    episodes = synthetic_episodes(2, frames=config.horizon + 2, size=scale.size, seeds=scale.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        train_stage1(episodes, tmp, config, scale.families[0], steps=1, progress=False)
        t1 = time.perf_counter()
        result = train_stage2(episodes, tmp, steps=1, context="sim", progress=False)
        t2 = time.perf_counter()
    facts = {"config": config.name, "image_size": config.image_size, "latent": [config.latent_channels,
             config.latent_size, config.latent_size], "horizon": config.horizon, "context_slots":
             config.context_slots, "parameters": n_params, "stage1_steps": scale.stage1_steps,
             "stage2_steps": scale.stage2_steps, "stage1_seconds_per_step": round(t1 - t0, 2),
             "stage2_seconds_per_step": round(t2 - t1, 2), "stage2_loss": result.losses[-1],
             "threads": torch.get_num_threads()}
    models = sum(2 * len(scale.train_seeds_of(f, st)) for st in scale.settings for f in scale.families_of(st))
    facts["stage2_models"] = models
    echo(f"\nconfiguration check ({scale.name}): " + json.dumps(facts))
    return facts
