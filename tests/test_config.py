"""One config object per step (vptwin_rt/config/): argparse built from the dataclass, the config built back from
parsed arguments, spelled as arguments again (what the bench runs), and keyed on what it computes."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace

import pytest

from vptwin_rt.config import add_arguments, from_namespace, group, key_of, opt, to_argv
from vptwin_rt.errors import VPTwinError


@dataclass(frozen=True, kw_only=True)
class _Shared:
    HELP_FORMAT = {"what": "everything"}

    level: int = opt("--level", default=3, type=int, help="how much of {what} (default 3)")


@dataclass(frozen=True, kw_only=True)
class _Toy:
    logs: tuple[str, ...] = opt("logs", nargs="+", help="inputs")
    family: str = opt("--family", choices=("a", "b"), help="required")
    seed: int = opt("--seed", default=0, type=int)
    gap: float = opt("--gap", default=1.0, type=float)
    tag: tuple[str, ...] = opt("--tag", default=[], action="append", metavar="K=V")
    more: tuple[str, ...] | None = opt("--more", default=None, nargs="+")
    bus: str | None = opt("--bus", default=None, nargs="?", const="tcp/127.0.0.1:7447", metavar="ENDPOINT")
    anchor: bool | None = opt("--anchor", default=None, action=argparse.BooleanOptionalAction)
    overwrite: bool = opt("--overwrite", default=False, action="store_true")
    model_group: str = opt("--model", default="")  # a field named apart from its flag
    shared: _Shared = group(_Shared, what="the toy")
    threads: int | None = opt("--threads", default=None, type=int, how=True)
    workers: int = opt("--workers", default=1, type=int, how=True, shown=True)

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise VPTwinError(f"--seed must be 0 or more, got {self.seed}")


def _parse(cls, argv):
    parser = argparse.ArgumentParser(prog="toy")
    add_arguments(parser, cls)
    return from_namespace(cls, parser.parse_args(argv))


@pytest.mark.parametrize("config", [
    _Toy(logs=("x.mcap",), family="a"),
    _Toy(logs=("x", "y z"), family="b", seed=4, gap=2.5, tag=("a=1", "b=[2]"), more=("m",), bus="tcp/127.0.0.1:7447",
         anchor=False, overwrite=True, model_group="vptwin", shared=_Shared(level=0), threads=2),
    _Toy(logs=("x",), family="a", bus="tcp/10.0.0.1:1", anchor=True),
])
def test_a_config_spelled_as_arguments_parses_back_to_itself(config):
    """Catches a flag spelled wrong, a value dropped (a list, a const, a --no- flag, a group) or a default that
    argparse and the dataclass disagree on."""
    assert _parse(_Toy, to_argv(config)) == config


def test_defaults_are_left_out_of_the_arguments_and_how_fields_out_of_the_key():
    """A shown field is spelled at its default too: the bench sets a step's threads by rewriting that value."""
    config = _Toy(logs=("x",), family="a", threads=3)
    assert to_argv(config) == ["x", "--family", "a", "--threads", "3", "--workers", "1"]
    key = key_of(config)
    assert "threads" not in key and "workers" not in key and key["shared"] == {"level": 3} and key["logs"] == ["x"]
    assert key_of(replace(config, threads=1)) == key and key_of(replace(config, seed=1)) != key


def test_help_comes_from_the_fields_with_the_groups_wording_and_argparses_metavars():
    parser = argparse.ArgumentParser(prog="toy")
    add_arguments(parser, _Toy)
    text = parser.format_help()
    assert "how much of the toy (default 3)" in text
    assert "--model MODEL" in text and "--tag K=V" in text and "--bus [ENDPOINT]" in text
    with pytest.raises(SystemExit):
        parser.parse_args(["x"])  # --family is required


def test_the_checks_run_when_a_config_is_made_from_arguments_and_by_hand():
    with pytest.raises(VPTwinError, match="--seed must be 0 or more, got -1"):
        _parse(_Toy, ["x", "--family", "a", "--seed", "-1"])
    with pytest.raises(VPTwinError, match="--seed must be 0 or more"):
        _Toy(logs=("x",), family="a", seed=-2)


def test_a_bad_value_is_one_line_from_the_cli(capsys):
    from vptwin_rt.cli import main

    assert main(["demo", "--jobs", "0"]) == 1
    assert capsys.readouterr().err.strip() == "vptwin demo: --jobs must be at least 1, got 0"
    assert main(["plan", "--family", "grasp_cup", "--trials", "1", "--out", "x", "--backend", "offline",
                 "--model", "m"]) == 1
    assert capsys.readouterr().err.strip() == "vptwin plan: --base-url and --model need --backend openai"


@pytest.mark.parametrize("scale, families, trials", [("micro", None, 1), ("small", ("grasp_cup", "wipe_table"), 3)])
def test_every_bench_command_parses_back_to_the_config_its_key_was_made_from(tmp_path, scale, families, trials):
    """The bench keys a step on its config and runs the command spelled from it: the CLI must read that command
    back as the same config (catches a step whose cached key and executed command disagree)."""
    from vptwin_rt.bench.plan import get_scale
    from vptwin_rt.bench.protocol import Bench
    from vptwin_rt.cli import _load_verbs, build_parser

    _load_verbs()
    parser = build_parser()
    bench = Bench(get_scale(scale, families), tmp_path / "out", planner_trials=trials, echo=lambda line: None)
    bench.keys = _AnyKey()
    checked = 0
    for step in bench.steps():
        argv = step.argv(None) if step.items is None else step.argv([])
        if step.items is not None or step.id.startswith(("train/", "train-policy/")):
            argv = _with_logs(argv, step)
        args = parser.parse_args(argv)
        key = key_of(from_namespace(args.config, args))
        params = dict(step.params)
        params.pop("model", None) if step.id.startswith("train/") else None
        if step.items is not None or step.id.startswith(("train/", "train-policy/")):
            key.pop("logs")
        assert key == params, step.id
        checked += 1
    assert checked > 20


class _AnyKey(dict):
    def __getitem__(self, key):
        return "k"


def _with_logs(argv: list[str], step) -> list[str]:
    """A per-episode step's (or a training step's) command given one made-up log, so it parses."""
    if "--logs" in argv:
        at = argv.index("--logs") + 1
        return [*argv[:at], "real/x.mcap", *argv[at:]]
    verb_words = 1
    return [*argv[:verb_words], "real/x.mcap", *argv[verb_words:]]
