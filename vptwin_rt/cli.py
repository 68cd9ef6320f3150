"""`vptwin` — the one command-line entry point. Each verb is a thin shell over a library call.

Every verb registers itself with `@verb(..., config=Cls)`: its options are the config dataclass `Cls`
(`vptwin_rt/config/`), its handler takes the config built from the parsed arguments and returns an exit code.
User errors (`VPTwinError`) print one line `vptwin <verb>: <message>` on stderr and exit 1, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from vptwin_rt.config import add_arguments, from_namespace, to_argv
from vptwin_rt.errors import VPTwinError

_VERBS: list[tuple[tuple[str, ...], str, type, Callable]] = []
VERB_OF: dict[type, tuple[str, ...]] = {}  # config class -> the verb it configures


def verb(*path: str, help: str, config: type):
    """Register a handler for `vptwin PATH...` whose options are the config dataclass `config`."""

    def register(fn: Callable):
        _VERBS.append((path, help, config, fn))
        VERB_OF[config] = path
        return fn

    return register


def command(config) -> list[str]:
    """The `vptwin` arguments that run `config`'s verb with it: the words a user would type."""
    if type(config) not in VERB_OF:
        _load_verbs()
    return [*VERB_OF[type(config)], *to_argv(config)]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vptwin", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    groups: dict[str, argparse._SubParsersAction] = {}
    for path, help_text, config, fn in _VERBS:
        parent = subparsers
        for depth, name in enumerate(path[:-1]):
            key = " ".join(path[: depth + 1])
            if key not in groups:
                group = parent.add_parser(name, help=f"{name} commands")
                groups[key] = group.add_subparsers(dest=f"verb_{depth + 1}", required=True, metavar="VERB")
            parent = groups[key]
        sub = parent.add_parser(path[-1], help=help_text, description=help_text)
        add_arguments(sub, config)
        sub.set_defaults(handler=fn, config=config, verb_name=" ".join(path))
    return parser


def main(argv: list[str] | None = None) -> int:
    _load_verbs()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(from_namespace(args.config, args)) or 0)
    except VPTwinError as exc:
        print(f"vptwin {args.verb_name}: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"vptwin {args.verb_name}: interrupted", file=sys.stderr)
        return 130


def _load_verbs() -> None:
    """Import the modules that define verbs (each registers itself on import)."""
    import importlib

    for module in _VERB_MODULES:
        importlib.import_module(module)


# One line per module that defines verbs. Keep in the order they appear in `vptwin --help`.
_VERB_MODULES: list[str] = [
    "vptwin_rt.verbs.bench",
    "vptwin_rt.verbs.demo",
    "vptwin_rt.verbs.record",
    "vptwin_rt.verbs.label",
    "vptwin_rt.verbs.log",
    "vptwin_rt.verbs.data",
    "vptwin_rt.verbs.twin",
    "vptwin_rt.verbs.train",
    "vptwin_rt.verbs.evaluate",
    "vptwin_rt.verbs.plan",
    "vptwin_rt.verbs.critic",
    "vptwin_rt.verbs.bus",
    "vptwin_rt.verbs.up",
    "vptwin_rt.verbs.view",
]


if __name__ == "__main__":
    # `python -m vptwin_rt.cli`: the verbs register on the importable module, not on this __main__ copy of it
    from vptwin_rt.cli import main as registered_main

    sys.exit(registered_main())
