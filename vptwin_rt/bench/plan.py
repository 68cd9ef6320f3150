"""The bench's scales: every size of the paper's video-prediction protocol, in one place.

A `Scale` says how much of the protocol runs and how big each part is: which task families (per setting),
how many attempts are recorded, frame size, rollout seeds, predictor config and training steps, the training
and evaluation seeds, and which families get the ablations. `micro` is for CI (seconds of training, one
family), `small` for a 2-core machine (hours), `paper` the published sizes (for a GPU; `--dry-run` checks
it on a CPU). Family and setting names come from `schemas.records`; the four VLM-authored families and the
two failure families from the paper (Experiment "Setup", Appendix "Fail-dest construction").
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from schemas.records import FAMILIES, PLANNING_FAMILIES, SETTINGS
from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor.config import PaperConfig

# The paper's VLM-authored set: wipe table, grasp cup, pickup cup and cloth, open and close drawer (277 eps).
VLM_FAMILIES: tuple[str, ...] = ("wipe_table", "grasp_cup", "pickup_cup_cloth", "open_close_drawer")
# Counterfactual failures exist for these two (Appendix "Fail-dest construction"; the planner's tasks too).
FAILURE_FAMILIES: tuple[str, ...] = PLANNING_FAMILIES
# Context-count ablation (fig:dest_ablation): k distinct rollouts cycled over the slots.
CONTEXT_KS: tuple[int, ...] = (0, 1, 3, 5, 7, 9, 10)
FAIL_KS: tuple[int, ...] = (1, 3)  # fail-context ablation (tab:fail_k_548)
CONTROL_SEEDS: tuple[int, ...] = (0, 1, 2)  # "10 -> 3" and "3 -> 3" (tab:context3_vs10_psnr)
ABLATION_EVAL_SEEDS: tuple[int, ...] = (0, 1, 2)  # k = 1..9 average these; k = 0 and k = 10 use seed 0
MAIN_MODELS: tuple[str, ...] = ("vptwin", "iws", "copy-last", "sim-seed0")


@dataclass(frozen=True)
class Scale:
    name: str
    families: tuple[str, ...]  # measured-catalog families (all six in the paper)
    vlm_families: tuple[str, ...]  # VLM-authored families (four in the paper)
    attempts: tuple[tuple[str, int], ...]  # recorded attempts per family (only verified successes are kept)
    size: int  # frame width = height, px
    seeds: int  # rollout bank seeds (0 nominal, 1.. randomized)
    config: str  # predictor config (vptwin_rt.predictor.config.CONFIGS)
    stage1_steps: int
    stage2_steps: int
    # training seeds of the ablation families' models (the paper: five), each with its own stage 1; others: 0
    train_seeds: tuple[int, ...]
    ablation_families: tuple[str, ...]  # context k, fail-context, 10 -> 3 / 3 -> 3, failmix
    failure_attempts: int  # perturbation plans tried per failure mode
    failure_modes: tuple[str, ...]  # `vptwin failures --modes` (empty: every mode of the family)
    eval_size: int  # frames scored at this size (0: native)
    fid_fvd: bool  # pooled FID / FVD (slow on a CPU; skipped without weights in any case)
    policy_steps: int = 2000  # the open-loop policy baseline's training steps (planning trials only)
    all_settings_ablations: bool = True  # False: context-count ablation and extra seeds on the first setting only

    @property
    def settings(self) -> tuple[str, ...]:
        return tuple(s for s in SETTINGS if self.families_of(s))

    def families_of(self, setting: str) -> tuple[str, ...]:
        """Families evaluated in `setting`, in the registry's order."""
        if setting == "measured-catalog":
            return self.families
        return tuple(f for f in self.families if f in self.vlm_families)

    def attempts_of(self, family: str) -> int:
        return dict(self.attempts)[family]

    @property
    def context_ks(self) -> tuple[int, ...]:
        """The ablation's k values this bank can show (k <= seeds); the largest is the main run itself."""
        return tuple(k for k in CONTEXT_KS if k <= self.seeds)

    def train_seeds_of(self, family: str, setting: str) -> tuple[int, ...]:
        """Every training seed for the ablation families (the seed spread is reported there) in the ablation
        settings, seed 0 elsewhere."""
        return self.train_seeds if family in self.ablation_families and setting in self.ablation_settings \
            else self.train_seeds[:1]

    @property
    def ablation_settings(self) -> tuple[str, ...]:
        """Settings of the context-count ablation and the extra training seeds: every setting, or the first."""
        return self.settings if self.all_settings_ablations else self.settings[:1]

    @property
    def fail_ks(self) -> tuple[int, ...]:
        return tuple(k for k in FAIL_KS if k < self.seeds)

    @property
    def failure_families(self) -> tuple[str, ...]:
        return tuple(f for f in self.ablation_families if f in FAILURE_FAMILIES)

    @property
    def failmix_setting(self) -> str:
        """Failures are authored on the VLM-authored twins (the paper's 277-episode set), when that runs."""
        return "vlm-authored" if "vlm-authored" in self.settings else self.settings[0]

    def with_families(self, families: tuple[str, ...]) -> Scale:
        """This scale restricted to (or extended to) `families`; attempts of new families: the scale's largest."""
        unknown = [f for f in families if f not in FAMILIES]
        if unknown:
            raise VPTwinError(f"--families: unknown family {unknown[0]!r}; expected some of {', '.join(FAMILIES)}")
        if not families:
            raise VPTwinError("--families: give at least one family")
        ordered = tuple(f for f in FAMILIES if f in families)
        default = max(n for _, n in self.attempts)
        attempts = tuple((f, dict(self.attempts).get(f, default)) for f in ordered)
        # A family keeps the role the scale gives it: a shard of a family without ablations runs none, so the
        # six shards together run what one six-family bench runs.
        ablation = tuple(f for f in ordered if f in self.ablation_families)
        scale = replace(self, families=ordered, attempts=attempts, ablation_families=ablation)
        for family in ordered:
            scale.check_test_split(family)
        return scale

    def check_test_split(self, family: str) -> None:
        """Stop before anything runs when the attempts give `family` no test episode (splits are drawn per
        variant from the attempts' schedule, so a few attempts over many variants can leave none)."""
        from vptwin_rt.world.families import assign_splits, episode_schedule  # lazy: mujoco

        n = self.attempts_of(family)
        if "test" not in assign_splits(family, episode_schedule(family, n)):
            raise VPTwinError(f"--families {family}: the {self.name} scale's {n} attempts give {family} no test "
                              "episode to score; use --scale small")


def _paper_attempts() -> tuple[tuple[str, int], ...]:
    """The published measured-catalog episode counts (train + val + test per family: 548 in all)."""
    from vptwin_rt.world.families import FAMILIES as TABLE  # lazy: mujoco

    return tuple((f, sum(TABLE[f].split_counts)) for f in FAMILIES)


SCALES: dict[str, Scale] = {
    # CI: one family (one variant, one placement: 6 attempts give 4 train / 1 val / 1 test), 32 px, 3 seeds.
    "micro": Scale(name="micro", families=("open_close_drawer",), vlm_families=VLM_FAMILIES,
                   attempts=(("open_close_drawer", 6),), size=32, seeds=3, config="micro",
                   stage1_steps=4, stage2_steps=4, train_seeds=(0,), ablation_families=("open_close_drawer",),
                   failure_attempts=2, failure_modes=("never_open",), eval_size=0, fid_fvd=False,
                   policy_steps=20),
    # This 2-core machine: the tiny config at 64 px (rollouts ~2.5 s per episode and setting for the rigid
    # families). 28 attempts keep ~26 (~19 train / 3-4 val / 3-4 test). 1800 stage-2 steps (~4.5 min per
    # model on two threads): at 600 and 1200 the action-only model stayed at or below copy-last on
    # grasp_cup's val split, at 1800 it passed it (docs/bench.md). One family and setting's main table:
    # stage 1 (shared by both settings) + two stage-2 models + rollouts + replays, about 12 minutes;
    # grasp_cup and open_close_drawer also train seeds 1 and 2 (measured-catalog, each with its own stage 1), a
    # 3-slot and a failmix model and run the ablations, the context-count one on measured-catalog only
    # (docs/bench.md).
    "small": Scale(name="small", families=FAMILIES, vlm_families=VLM_FAMILIES,
                   attempts=tuple((f, 28) for f in FAMILIES), size=64, seeds=10, config="tiny",
                   stage1_steps=1500, stage2_steps=1800, train_seeds=(0, 1, 2),
                   ablation_families=("grasp_cup", "open_close_drawer"), failure_attempts=12, failure_modes=(),
                   eval_size=64, fid_fvd=True, all_settings_ablations=False),
}


def paper_scale() -> Scale:
    """The published sizes (Appendix "Video Prediction Implementation Details"): 548 measured-catalog episodes,
    128 px, ten rollouts, the paper config's 1,000,005 steps per stage, five training seeds, every ablation."""
    paper = PaperConfig()
    return Scale(name="paper", families=FAMILIES, vlm_families=VLM_FAMILIES, attempts=_paper_attempts(),
                 size=paper.image_size, seeds=10, config="paper", stage1_steps=paper.stage1_steps,
                 stage2_steps=paper.stage2_steps, train_seeds=(0, 1, 2, 3, 4), ablation_families=FAMILIES,
                 failure_attempts=12, failure_modes=(), eval_size=128, fid_fvd=True)


SCALE_NAMES: tuple[str, ...] = ("micro", "small", "paper")


def get_scale(name: str, families: tuple[str, ...] | None = None) -> Scale:
    if name not in SCALE_NAMES:
        raise VPTwinError(f"--scale: unknown scale {name!r}; expected one of {', '.join(SCALE_NAMES)}")
    scale = paper_scale() if name == "paper" else SCALES[name]
    return scale.with_families(families) if families else scale
