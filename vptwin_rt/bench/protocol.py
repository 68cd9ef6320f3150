"""`vptwin bench`'s protocol: which steps the paper's video-prediction protocol runs, each from a verb's config.

record -> rollouts (measured-catalog: every family; vlm-authored: the paper's four) -> failures -> train
(per family one stage 1; per setting VPTwin-Core `--context sim` and the action-only baseline `--context
none` from it, same budget) -> replay of the test split (vptwin, iws, copy-last, sim-seed0) -> ablation
replays (context count k, fail-context, 10 -> 3 and 3 -> 3, failmix vs success-only on failure episodes)
-> eval -> report. Every step is a verb's config (`vptwin_rt/config/`), keyed on what it computes (`key_of`)
and run as the `vptwin ...` command a user would type (`command`) by the executor (`executor`), which
decides when a step is already done.

Paths of every artifact are spelled once, in `Layout`; file names come from `schemas.artifacts`.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from replay import expand_logs, open_log
from schemas.artifacts import bank_path, failure_path, is_derived, prediction_path
from schemas.records import PLANNING_FAMILIES, failed_seeds
from vptwin_rt.bench.executor import Executor, Step
from vptwin_rt.bench.plan import ABLATION_EVAL_SEEDS, CONTROL_SEEDS, Scale
from vptwin_rt.cli import command
from vptwin_rt.config import key_of
from vptwin_rt.config.bench import ShardConfig
from vptwin_rt.config.evaluate import FAILED_POOL, EvalConfig, ReplayConfig, ReportConfig
from vptwin_rt.config.plan import PlanConfig
from vptwin_rt.config.record import RecordConfig
from vptwin_rt.config.train import TrainConfig, TrainPolicyConfig
from vptwin_rt.config.twin import FailuresConfig, RolloutsConfig
from vptwin_rt.config.view import ViewConfig
from vptwin_rt.device import resolve_device
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import atomic_write_text
from vptwin_rt.predictor import checkpoint as ckpt
from vptwin_rt.predictor.config import make_config
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.predictor.synthetic import synthetic_episodes
from vptwin_rt.predictor.training import train_stage1, train_stage2
from vptwin_rt.twin.failures import MODE_FAMILIES, MODES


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
    def facts(self) -> Path:
        return self.root / "bench.json"  # what was asked for (scale, families, the command), read by the shard

    @property
    def shard(self) -> Path:
        return self.root / "shard"  # the run's results packed for committing (`vptwin shard`)

    @property
    def recording(self) -> Path:
        return self.root / "bench.rrd"

    @property
    def latents(self) -> Path:
        return self.root / "latents"  # clips encoded by each family's stage 1, shared by its models and replays



def _shown(path: Path) -> str:
    """A path as the commands spell it: relative to the working directory (the bench's output folder)."""
    text = os.path.relpath(path)
    return text if not text.startswith("../..") else str(path)


def _paths(paths) -> tuple[str, ...]:
    return tuple(_shown(p) for p in paths)


class Bench(Executor):
    """The protocol of one scale into one output folder (see module doc)."""

    def __init__(self, scale: Scale, out: Path, *, planner_trials: int = 0, recording: bool = False,
                 command_line: str = "", device: str = "cpu", **executor) -> None:
        super().__init__(out, **executor)
        self.scale, self.layout = scale, Layout(self.root)
        self.planner_trials, self.recording = planner_trials, recording
        # where the training, replay, planning and eval steps run their networks: how, not what (out of the keys,
        # so a GPU run finds the CPU runs' steps done and the other way round, as with --threads)
        self.device = device
        self.command_line = command_line  # how the run was asked for (the shard names it)
        self._meta: dict[tuple[str, str], object] = {}

    @property
    def steps_file(self) -> Path:
        return self.layout.steps_file

    def write_facts(self) -> None:
        """What the run was asked for (the shard reads it); left alone when unchanged."""
        facts = {"scale": self.scale.name, "families": list(self.scale.families),
                 "planner_trials": self.planner_trials, "command": self.command_line}
        text = json.dumps(facts, indent=1) + "\n"
        self.root.mkdir(parents=True, exist_ok=True)
        if not self.layout.facts.is_file() or self.layout.facts.read_text() != text:
            atomic_write_text(self.layout.facts, text)

    # -- what is on disk -------------------------------------------------------------------------------------
    def meta(self, path: Path):
        sha = self.cache.sha256(path) or ""
        key = (str(path), sha)
        if key not in self._meta:
            with open_log(path) as log:
                self._meta[key] = log.meta
        return self._meta[key]

    def episodes(self, family: str | None = None) -> list[Path]:
        if not self.layout.real.is_dir():
            return []
        logs = [p for p in expand_logs([self.layout.real]) if not is_derived(p) and p.parent == self.layout.real]
        return [p for p in logs if family is None or self.meta(p).family == family]

    def banks(self, family: str, setting: str, split: str | None) -> list[Path]:
        """The family's rollout banks of `setting` whose split is `split` (VLM-rejected banks have none)."""
        found = [bank_path(p, setting) for p in self.episodes(family)]
        return [b for b in found if b.is_file() and (split is None or self.meta(b).split == split)]

    def failure_logs(self, family: str, split: str) -> list[Path]:
        if not self.layout.failures.is_dir():
            return []
        return [p for p in expand_logs([self.layout.failures])
                if not p.name.endswith(".partial") and self.meta(p).family == family and self.meta(p).split == split]

    def failed_seeds(self, bank: Path) -> list[int]:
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
        if self.plans:
            steps += self._planning()
        steps.append(self._eval())
        steps.append(self._report())
        steps.append(self._shard())
        if self.recording:
            view = ViewConfig(logs=(_shown(L.predictions(s.settings[0])),), save=_shown(L.recording))
            steps.append(Step("view", "save a Rerun recording of the test episodes and their predictions",
                              key_of(view), lambda _: command(view), inputs=lambda: {"eval": self.keys["eval"]},
                              outputs=lambda: [L.recording]))
        return steps

    def _record(self, family: str) -> Step:
        s, L = self.scale, self.layout
        config = RecordConfig(family=family, episodes=s.attempts_of(family), size=s.size, seed=0, out=_shown(L.real))
        return Step(f"record/{family}", f"record {family} trials from the proxy-real world", key_of(config),
                    lambda _: command(config), outputs=lambda: self.episodes(family), source=True)

    def _rollouts(self, setting: str) -> Step:
        s = self.scale
        families = s.families_of(setting)
        config = RolloutsConfig(logs=(), setting=setting, seeds=s.seeds, overwrite=True)

        def items():
            return {p.name: ({"log": self.cache.sha256(p)}, lambda p=p: [bank_path(p, setting)])
                    for f in families for p in self.episodes(f)}

        def argv(ids):
            return command(replace(config, logs=_paths(self.layout.real / i for i in
                                                        (ids if ids is not None else items()))))

        return Step(f"rollouts/{setting}", f"build the {setting} rollout banks ({', '.join(families)})",
                    _key(config), argv, items=items)

    def _failures(self) -> Step:
        s, L = self.scale, self.layout
        config = FailuresConfig(logs=(), out=_shown(L.failures), setting=s.failmix_setting,
                                attempts=s.failure_attempts, modes=",".join(s.failure_modes), overwrite=True)

        def modes_of(family: str) -> list[str]:
            return [m for m in (s.failure_modes or MODES) if MODE_FAMILIES[m] == family]

        def items():
            # every file the episode's modes can make (stamps hash the ones that exist; an interrupted run's
            # episode counts as made only when all of them are there)
            return {p.name: ({"log": self.cache.sha256(p)},
                             lambda p=p, f=f: [failure_path(L.failures, p, m) for m in modes_of(f)])
                    for f in s.failure_families if f in s.families for p in self.episodes(f)}

        def argv(ids):
            return command(replace(config, logs=_paths(L.real / i for i in (ids if ids is not None else items()))))

        return Step("failures", f"synthesize counterfactual failures ({', '.join(s.failure_families)})",
                    _key(config), argv, items=items)

    def _train(self, step_id: str, title: str, config: TrainConfig, logs: Callable[[], list[Path]],
               needs: list[str]) -> Step:
        # How it runs, not what it computes (out of the key): the thread count, the latent cache and the device
        config = replace(config, threads=self.job_threads, device=self.device,
                         latent_cache=_shown(self.layout.latents) if config.stage1 else None)
        out = Path(config.out)

        def inputs():
            return {**self.cache.hashes(logs()), **{n: self.keys[n] for n in needs}}

        def resumable() -> int:
            if config.stage == 2:  # on the stage 1 it started from (train refuses to resume on another)
                source, here = Path(config.stage1) / ckpt.weights_file(1), out / ckpt.weights_file(1)
                if not here.is_file() or self.cache.sha256(source) != self.cache.sha256(here):
                    return 0
            return ckpt.resumable_steps(out, config.stage, config.steps)

        # The model config's fields, not just its name: a changed default of the size retrains what it shaped
        params = {"model": make_config(config.model_config).to_dict(), **_key(config)}
        return Step(step_id, title, params, lambda _: command(replace(config, logs=_paths(logs()))), inputs=inputs,
                    outputs=lambda: sorted(p for p in out.iterdir() if p.is_file()) if out.is_dir() else [],
                    needs=tuple(needs), concurrent=True, resumable=resumable)

    def _training(self, family: str) -> list[Step]:
        """Per training seed of the family, its own stage 1 (seed 0's is `core`, shared by the ablation models
        and the other settings' seed-0 models) and from it both learned models, so a seed spread covers both
        stages; the 3-slot and failmix models start from seed 0's."""
        s, L = self.scale, self.layout
        seeds = sorted({seed for st in s.settings if family in s.families_of(st)
                        for seed in s.train_seeds_of(family, st)})

        def core(seed: int) -> str:
            return _shown(L.model(family, None, "core" if seed == 0 else f"core-s{seed}"))

        def stage1_step(seed: int) -> str:
            return f"train/{family}/stage1" + ("" if seed == 0 else f"-s{seed}")

        def stage2(model: str, seed: int, **options) -> TrainConfig:
            out = _shown(L.model(family, setting, f"{model}-s{seed}"))
            return TrainConfig(stage=2, family=family, logs=(), out=out, model_config=s.config, stage1=core(seed),
                               steps=s.stage2_steps, seed=seed, **options)

        def train_logs():
            return [p for p in self.episodes(family) if self.meta(p).split == "train"]

        steps = []
        for seed in seeds:
            stage1 = TrainConfig(stage=1, family=family, logs=(), out=core(seed), model_config=s.config,
                                 steps=s.stage1_steps, image_size=s.size, seed=seed)
            steps.append(self._train(stage1_step(seed), f"train stage 1 of {family} (encoder + consistency decoder)"
                                     + ("" if seed == 0 else f", training seed {seed}"), stage1, train_logs, []))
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
                        f"train stage 2 of {label}, {family}, {setting}, training seed {seed}",
                        stage2(model, seed, context=context), train_banks, [stage1_step(seed)]))
            if family in s.ablation_families and setting == s.settings[0] and s.seeds >= len(CONTROL_SEEDS):
                steps.append(self._train(
                    f"train/{family}/{setting}/vptwin3slot-s0",
                    f"train stage 2 of VPTwin-Core with 3 conditioning slots (the 3 -> 3 control), {family}",
                    stage2("vptwin3slot", 0, context="sim", context_slots=len(CONTROL_SEEDS)), train_banks,
                    [stage1_step(0)]))
            if family in s.failure_families and setting == s.failmix_setting:
                steps.append(self._train(
                    f"train/{family}/{setting}/failmix-s0",
                    f"train stage 2 of VPTwin-Core on successes + failures (failmix), {family}",
                    stage2("failmix", 0, context="sim", failmix=True),
                    lambda st=setting: self.banks(family, st, "train") + self.failure_logs(family, "train"),
                    [stage1_step(0)]))  # the failure logs' own hashes, not the failures step's key: a test
                #   episode's new failure leaves this model alone
        return steps

    def _replay(self, step_id: str, title: str, folder: str, sources: Callable[[], list[Path]], name: str,
                predictor: str, model_step: str | None, **options) -> Step:
        """Replay `sources` through `predictor` into the predictions folder of setting `folder`; `options`: the
        rest of its ReplayConfig."""
        out = self.layout.predictions(folder)
        cache = _shown(self.layout.latents) if model_step else None  # changes no frame (out of the key)
        config = ReplayConfig(logs=(), predictor=predictor, name=name, out=_shown(out), latent_cache=cache,
                              overwrite=True, device=self.device, **options)

        def items():
            result = {}
            for p in sources():
                episode = self.meta(p).source_episode if self.meta(p).outcome != "failure" else ""
                episode = episode or self.meta(p).episode_id
                result[p.name] = ({"source": self.cache.sha256(p)}, lambda e=episode: [prediction_path(out, e, name)])
            return result

        def argv(ids):
            by_name = {p.name: p for p in sources()}
            return command(replace(config, logs=_paths(by_name[i] for i in (ids if ids is not None else by_name))))

        return Step(step_id, title, _key(config), argv, items=items, model_step=model_step)

    def _model(self, family: str, setting: str, name: str) -> tuple[str, str]:
        """(checkpoint dir, training step id) of a trained model."""
        return _shown(self.layout.model(family, setting, name)), f"train/{family}/{setting}/{name}"

    def _main_replays(self, family: str, setting: str) -> list[Step]:
        s = self.scale

        def test():
            return self.banks(family, setting, "test")

        steps = []
        for model in ("vptwin", "iws"):
            for seed in s.train_seeds_of(family, setting):
                name = model if seed == 0 else f"{model}-s{seed}"
                ckpt_dir, train = self._model(family, setting, f"{model}-s{seed}")
                steps.append(self._replay(f"replay/{setting}/{family}/{name}",
                                          f"replay the {family} test episodes ({setting}) through {name}",
                                          setting, test, name, ckpt_dir, train, setting=setting, split="test",
                                          model=model))
        for name in ("copy-last", "sim-seed0"):
            steps.append(self._replay(f"replay/{setting}/{family}/{name}",
                                      f"replay the {family} test episodes ({setting}) through {name}", setting,
                                      test, name, name, None, setting=setting, split="test"))
        return steps

    def _fail_context_replays(self, family: str, setting: str) -> list[Step]:
        """The fail-context ablation (tab:fail_k_548) on every family, not only the ablation ones: it needs test
        banks holding failed rollouts, which the ablation families' may not have, and costs only replays."""
        s = self.scale
        ckpt_dir, train = self._model(family, setting, "vptwin-s0")
        steps = []
        for k in s.fail_ks:
            name = f"vptwin-fail-k{k}"
            steps.append(self._replay(
                f"replay/{setting}/{family}/{name}",
                f"fail-context ablation: {family} ({setting}), the {k} lowest-index failed rollouts", setting,
                lambda k=k: [b for b in self.banks(family, setting, "test") if len(self.failed_seeds(b)) >= k],
                name, ckpt_dir, train, setting=setting, split="test", model="vptwin", context_k=k,
                context_seeds=FAILED_POOL, context_label="fail"))
        return steps

    def _ablation_replays(self, family: str, setting: str) -> list[Step]:
        s = self.scale

        def test():
            return self.banks(family, setting, "test")

        common = {"setting": setting, "split": "test"}
        ckpt_dir, train = self._model(family, setting, "vptwin-s0")
        steps = []
        for k in (s.context_ks[:-1] if setting in s.ablation_settings else ()):  # the largest k: the main run
            for seed in (ABLATION_EVAL_SEEDS if k > 0 else (0,)):
                name = f"vptwin-k{k}-e{seed}"
                steps.append(self._replay(f"replay/{setting}/{family}/{name}",
                                          f"context-count ablation: {family} ({setting}), k={k}, evaluation seed "
                                          f"{seed}", setting, test, name, ckpt_dir, train, **common, model="vptwin",
                                          context_k=k, seed=seed))
        controls = ",".join(map(str, CONTROL_SEEDS))
        if setting == s.settings[0] and s.seeds >= len(CONTROL_SEEDS):
            steps.append(self._replay(f"replay/{setting}/{family}/vptwin-10to3",
                                      f"10 -> 3 control: {family}, seeds {controls} shown to the 10-slot model",
                                      setting, test, "vptwin-10to3", ckpt_dir, train, **common, model="vptwin",
                                      context_k=3, context_seeds=controls, context_label="first3"))
            ckpt3, train3 = self._model(family, setting, "vptwin3slot-s0")
            steps.append(self._replay(f"replay/{setting}/{family}/vptwin3slot-3to3",
                                      f"3 -> 3 control: {family}, seeds {controls} shown to the 3-slot model",
                                      setting, test, "vptwin3slot-3to3", ckpt3, train3, **common,
                                      model="vptwin-3slot", context_k=3, context_seeds=controls,
                                      context_label="first3"))
        if family in s.failure_families and setting == s.failmix_setting:
            def failures():
                return self.failure_logs(family, "test")

            ckpt_fm, train_fm = self._model(family, setting, "failmix-s0")
            for start in ("first", "perturbed"):
                for model, (c, t) in (("failmix", (ckpt_fm, train_fm)), ("vptwin", (ckpt_dir, train))):
                    name = f"{model}-failure-{start}"
                    who = "failmix" if model == "failmix" else "success-only VPTwin-Core"
                    steps.append(self._replay(f"replay/{setting}/{family}/{name}",
                                              f"failure episodes of {family} through {who}, from the {start} frame",
                                              setting, failures, name, c, t, split="test", model=model, start=start))
        return steps

    @property
    def plans(self) -> bool:
        """Whether the run has planning trials: --planner-trials and a planning family among its families (a shard
        of another family has none, and no trials folder to score)."""
        return bool(self.planner_trials) and any(f in PLANNING_FAMILIES for f in self.scale.families)

    def _planning(self) -> list[Step]:
        """Critic-mode trials (tab:real_critic) on each planning family of the scale: the staged VPTwin planner
        judging with the failure-aware model (failmix, where the scale trains one), the SIMPACT-style sim-only
        planner, and the open-loop policy trained on the family's train split (no decision to judge)."""
        s, L = self.scale, self.layout

        steps = []
        for family in (f for f in s.families if f in PLANNING_FAMILIES):
            if family in s.failure_families:
                ckpt_dir, train = self._model(family, s.failmix_setting, "failmix-s0")
            else:
                ckpt_dir, train = self._model(family, s.settings[0], "vptwin-s0")
            # threads, device: how it runs, not what it computes (out of the key)
            common = {"family": family, "trials": self.planner_trials, "size": s.size, "seed": 0,
                      "threads": self.threads, "device": self.device}
            for planner in ("vptwin", "sim-only"):
                # VPTwin derives its motion note from the recorded demos and judges with the trained model;
                # the SIMPACT-style baseline gets neither
                learned = {"demos": _shown(L.real), "predictor": ckpt_dir} if planner == "vptwin" else {}
                out = L.trials / family / planner
                config = PlanConfig(**common, critic=True, planner=planner, **learned, seeds=s.seeds,
                                    out=_shown(out), overwrite=True)
                inputs = (lambda t=train, f=family: {"model": self.keys[t], **self.cache.hashes(self.episodes(f))}) \
                    if planner == "vptwin" else (lambda: {})
                # a planner keeps about one core busy (the simulation is single-threaded): with --jobs they run
                # side by side, each on its share of torch threads
                steps.append(Step(f"plan/{family}/{planner}", f"plan {self.planner_trials} {family} trials with the "
                                  f"{planner} planner in critic mode (execute even when rejected)", key_of(config),
                                  lambda _, c=config: command(c), inputs=inputs,
                                  outputs=lambda o=out: sorted(o.glob("*.mcap")) if o.is_dir() else [],
                                  needs=(train,) if planner == "vptwin" else (), concurrent=True))
            steps += self._policy_steps(family, common)
        return steps

    def _policy_steps(self, family: str, common: dict) -> list[Step]:
        """The open-loop policy baseline (the paper's pi0.5 row): trained on the family's train split, then run
        without verification."""
        L = self.layout
        policy, out = L.root / "policies" / family, L.trials / family / "open-loop"
        train = TrainPolicyConfig(family=family, logs=(), out=_shown(policy), steps=self.scale.policy_steps,
                                  threads=self.threads, device=self.device)
        plan = PlanConfig(**common, planner="open-loop", policy=_shown(policy), out=_shown(out), overwrite=True)

        def train_logs() -> list[Path]:
            return [p for p in self.episodes(family) if self.meta(p).split == "train"]

        return [Step(f"train-policy/{family}", f"train the open-loop policy baseline on {family}'s train split",
                     _key(train), lambda _: command(replace(train, logs=_paths(train_logs()))),
                     inputs=lambda: self.cache.hashes(train_logs()),
                     outputs=lambda: sorted(p for p in policy.iterdir() if p.is_file()) if policy.is_dir() else [],
                     concurrent=True),
                Step(f"plan/{family}/open-loop", f"run {self.planner_trials} {family} trials of the open-loop policy "
                     "(no verification)", key_of(plan), lambda _: command(plan),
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

        targets = [L.root / "predictions"] + ([L.trials] if self.plans else [])
        config = EvalConfig(logs=_paths(targets), db=_shown(L.db), skip_unavailable=True, size=s.eval_size,
                            no_fid_fvd=not s.fid_fvd, device=self.device)
        return Step("eval", "score every prediction (and planner critic) into DuckDB (LPIPS / FID / FVD skipped "
                    "unless their weights are installed)", key_of(config), lambda _: command(config),
                    inputs=lambda: self.cache.hashes(scored()), outputs=lambda: [L.db])

    def _report(self) -> Step:
        L = self.layout
        config = ReportConfig(db=_shown(L.db), out=_shown(L.report), steps=_shown(L.steps_file))
        return Step("report", "write the report: the paper's tables, goal lines, step wall times, plots",
                    key_of(config), lambda _: command(config),
                    inputs=lambda: {"eval": self.keys["eval"], **self.cache.hashes([L.steps_file])},
                    outputs=lambda: sorted(p for p in L.report.iterdir() if p.is_file()) if L.report.is_dir() else [],
                    reads_steps=True)


    def _shard(self) -> Step:
        L = self.layout
        config = ShardConfig(bench=".", out=_shown(L.shard))

        def inputs():
            return {"report": self.keys["report"], **self.cache.hashes([L.steps_file, L.facts])}

        return Step("shard", "pack the results into a shard to commit (tables, steps, recording hashes, code)",
                    key_of(config), lambda _: command(config), inputs=inputs,
                    # the step list the report read (written before it): a step list rewritten here as well
                    # would hold the report's own entry, and differ between a run and its cached re-run
                    outputs=lambda: sorted(p for p in L.shard.rglob("*") if p.is_file()) if L.shard.is_dir() else [])


def _key(config) -> dict:
    """A per-episode (or per-log-set) step's key: what its config computes, less the logs it is given (the
    items' or inputs' own hashes cover them)."""
    key = key_of(config)
    key.pop("logs", None)
    return key


def check_config(scale: Scale, echo: Callable[[str], None] = print, device: str = "cpu") -> dict:
    """`--dry-run`: the scale's predictor config at its frame size, checked by one training step per stage on
    synthetic episodes (shapes, parameter counts, seconds per step) on `device`, without any recorded data."""
    config = make_config(scale.config, image_size=scale.size, checkpoint_every=10**9)
    if config.image_size % 2 ** config.latent_downsample:
        raise VPTwinError(f"scale {scale.name}: {scale.size} px is not divisible by {2 ** config.latent_downsample}")
    model = VPTwinCore(config, with_dynamics=True)
    n_params = sum(p.numel() for p in model.parameters())
    episodes = synthetic_episodes(2, frames=config.horizon + 2, size=scale.size, seeds=scale.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        on = resolve_device(device)
        train_stage1(episodes, tmp, config, scale.families[0], steps=1, progress=False, device=on)
        t1 = time.perf_counter()
        result = train_stage2(episodes, tmp, steps=1, context="sim", progress=False, device=on)
        t2 = time.perf_counter()
    facts = {"config": config.name, "image_size": config.image_size, "latent": [config.latent_channels,
             config.latent_size, config.latent_size], "horizon": config.horizon, "context_slots":
             config.context_slots, "parameters": n_params, "stage1_steps": scale.stage1_steps,
             "stage2_steps": scale.stage2_steps, "stage1_seconds_per_step": round(t1 - t0, 2),
             "stage2_seconds_per_step": round(t2 - t1, 2), "stage2_loss": result.losses[-1],
             "threads": torch.get_num_threads(), "device": str(on)}
    models = sum(2 * len(scale.train_seeds_of(f, st)) for st in scale.settings for f in scale.families_of(st))
    facts["stage2_models"] = models
    echo(f"\nconfiguration check ({scale.name}): " + json.dumps(facts))
    return facts
