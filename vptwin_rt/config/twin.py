"""`vptwin rollouts` and `vptwin failures`' configs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from replay import expand_logs
from schemas.artifacts import is_derived
from schemas.records import SETTINGS
from vptwin_rt.config import group, opt
from vptwin_rt.config.common import BackendOptions, ray
from vptwin_rt.errors import VPTwinError
from vptwin_rt.twin.failures import MODES


def _episode_logs(paths: tuple[str, ...]) -> list[Path]:
    """The episode logs among `paths` (banks, predictions, failures and .partial files left out), all present."""
    logs = [p for p in expand_logs(paths) if not is_derived(p)]  # banks, predictions, failures, .partial
    if not logs:
        raise VPTwinError(f"no episode logs in {' '.join(map(str, paths))}")
    for p in logs:
        if not p.exists():
            raise VPTwinError(f"{p}: no such file")
    return logs


@dataclass(frozen=True, kw_only=True)
class RolloutsConfig:
    """The rollout bank of each episode: randomized twin rollouts of its recorded actions (`build_banks` checks
    the values)."""

    logs: tuple[str, ...] = opt("logs", nargs="+", help="episode logs (.mcap) or folders of them")
    setting: str = opt("--setting", choices=SETTINGS)
    seeds: int = opt("--seeds", default=10, type=int, help="seed 0 (nominal) .. N-1 (randomized); default 10")
    workers: int = opt("--workers", default=2, type=int,
                       help="worker processes (default 2; with a local --ray: its CPUs)", how=True)
    overwrite: bool = opt("--overwrite", default=False, action="store_true", help="rebuild banks that already exist")
    ray: str | None = ray()
    backend: BackendOptions = group(BackendOptions, what="the vlm-authored setting's scene parse")
    json: bool = opt("--json", default=False, action="store_true", help="print one JSON object per episode",
                     how=True)

    def __post_init__(self) -> None:
        if self.backend.chat() is not None and self.setting != "vlm-authored":
            raise VPTwinError("--backend openai parses scenes for --setting vlm-authored only (measured-catalog "
                              "twins use no parse)")

    def episode_logs(self) -> list[Path]:
        """The episode logs named (banks and other derived logs left out); VPTwinError when there is none."""
        return _episode_logs(self.logs)

    def scene_parser(self):
        """The scene parser the --backend flags choose: None (the offline OpenCV parser) or a VLM's."""
        chat = self.backend.chat()
        if chat is None:
            return None
        from vptwin_rt.planner.vlm import VLMSceneParser, scene_client  # lazy: cv2, mujoco, pinocchio

        return VLMSceneParser(scene_client(chat))


@dataclass(frozen=True, kw_only=True)
class FailuresConfig:
    """Counterfactual failure episodes synthesized from successful ones (grasp, drawer never-open / fail-close)."""

    logs: tuple[str, ...] = opt("logs", nargs="+", help="successful episode logs (grasp_cup, open_close_drawer)")
    out: str = opt("--out", help="folder for the failure episode logs")
    setting: str = opt("--setting", default="vlm-authored", choices=SETTINGS,
                       help="twin assets (the paper uses the VLM-authored ones; default)")
    modes: str = opt("--modes", default="",
                     help="comma list of grasp, never_open, fail_close (default: all that apply)")
    attempts: int = opt("--attempts", default=12, type=int, help="perturbation plans tried per mode before giving up")
    workers: int = opt("--workers", default=2, type=int, how=True)
    overwrite: bool = opt("--overwrite", default=False, action="store_true")
    json: bool = opt("--json", default=False, action="store_true", how=True)

    def __post_init__(self) -> None:
        self.mode_list()

    def mode_list(self) -> tuple[str, ...] | None:
        """The --modes asked for; None: all that apply to each episode."""
        modes = tuple(m.strip() for m in self.modes.split(",") if m.strip()) or None
        for m in modes or ():
            if m not in MODES:
                raise VPTwinError(f"--modes: unknown mode {m!r}; expected {', '.join(MODES)}")
        return modes

    def episode_logs(self) -> list[Path]:
        """The episode logs named (banks and other derived logs left out); VPTwinError when there is none."""
        return _episode_logs(self.logs)
