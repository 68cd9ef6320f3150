"""`vptwin rollouts` (the rollout bank) and `vptwin failures` (counterfactual failure episodes)."""

from __future__ import annotations

import json
from pathlib import Path

from schemas.records import SETTINGS
from vptwin_rt.cli import verb
from vptwin_rt.errors import VPTwinError
from vptwin_rt.planner.chat import add_backend_args, config_from_args
from vptwin_rt.scaleout import add_ray_arg


def _episode_logs(paths: list[str]) -> list[Path]:
    from replay import expand_logs
    from schemas.artifacts import is_derived

    logs = [p for p in expand_logs(paths) if not is_derived(p)]  # banks, predictions, failures, .partial
    if not logs:
        raise VPTwinError(f"no episode logs in {' '.join(paths)}")
    for p in logs:
        if not p.exists():
            raise VPTwinError(f"{p}: no such file")
    return logs


def _rollouts_args(p) -> None:
    p.add_argument("logs", nargs="+", help="episode logs (.mcap) or folders of them")
    p.add_argument("--setting", required=True, choices=SETTINGS)
    p.add_argument("--seeds", type=int, default=10, help="seed 0 (nominal) .. N-1 (randomized); default 10")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2; with a local --ray: its CPUs)")
    p.add_argument("--overwrite", action="store_true", help="rebuild banks that already exist")
    add_ray_arg(p)
    add_backend_args(p, what="the vlm-authored setting's scene parse")
    p.add_argument("--json", action="store_true", help="print one JSON object per episode")


@verb("rollouts", help="Build the rollout bank: randomized twin rollouts of each episode's recorded actions",
      args=_rollouts_args)
def rollouts(args) -> int:
    from vptwin_rt.twin.bank import build_banks

    results = build_banks(_episode_logs(args.logs), args.setting, seeds=args.seeds, workers=args.workers,
                          overwrite=args.overwrite, ray=args.ray, parser=_scene_parser(args))
    for r in results:
        if args.json:
            print(json.dumps({"path": str(r.path), "skipped": r.skipped, "accepted": r.accepted,
                              "reason": r.reason}))
        else:
            state = "exists, skipped" if r.skipped else ("accepted" if r.accepted else "rejected")
            print(f"{r.path}: {state}{' - ' + r.reason if r.reason else ''}")
    return 0


def _scene_parser(args):
    """The scene parser the --backend flags choose: None (the offline OpenCV parser) or a VLM's."""
    chat = config_from_args(args)
    if chat is None:
        return None
    if args.setting != "vlm-authored":
        raise VPTwinError("--backend openai parses scenes for --setting vlm-authored only (measured-catalog twins "
                          "use no parse)")
    from vptwin_rt.planner.vlm import VLMSceneParser, scene_client

    return VLMSceneParser(scene_client(chat))


def _failures_args(p) -> None:
    p.add_argument("logs", nargs="+", help="successful episode logs (grasp_cup, open_close_drawer)")
    p.add_argument("--out", required=True, help="folder for the failure episode logs")
    p.add_argument("--setting", default="vlm-authored", choices=SETTINGS,
                   help="twin assets (the paper uses the VLM-authored ones; default)")
    p.add_argument("--modes", default="", help="comma list of grasp, never_open, fail_close (default: all that apply)")
    p.add_argument("--attempts", type=int, default=12, help="perturbation plans tried per mode before giving up")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--json", action="store_true")


@verb("failures", help="Synthesize counterfactual failure episodes (grasp, drawer never-open / fail-close)",
      args=_failures_args)
def failures(args) -> int:
    from vptwin_rt.twin.failures import MODES
    from vptwin_rt.twin.synth import synthesize

    modes = tuple(m.strip() for m in args.modes.split(",") if m.strip()) or None
    for m in modes or ():
        if m not in MODES:
            raise VPTwinError(f"--modes: unknown mode {m!r}; expected {', '.join(MODES)}")
    results = synthesize(_episode_logs(args.logs), Path(args.out), setting=args.setting, modes=modes,
                         attempts=args.attempts, workers=args.workers, overwrite=args.overwrite)
    for r in results:
        if args.json:
            print(json.dumps({"source": str(r.source), "mode": r.mode, "path": str(r.path) if r.path else None,
                              "attempts": r.attempts, "reason": r.reason}))
        else:
            print(f"{r.source} [{r.mode}]: {r.path or 'none'} ({r.attempts} plans) - {r.reason}")
    return 0
