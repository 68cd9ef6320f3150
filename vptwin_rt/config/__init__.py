"""One config object per step: a verb's options are one frozen dataclass, and everything else comes from it.

A config's fields are declared with `opt(...)` (a command-line option or positional) or `group(...)` (a shared
set of options, e.g. the VLM backend's, laid out inline). From the class:

* `add_arguments(parser, cls)` builds the verb's argparse options, in field order;
* `from_namespace(cls, ns)` builds the config from parsed arguments; lists become tuples, so configs are
  immutable and comparable, and the class's `__post_init__` checks its values (raising `VPTwinError`, which
  the CLI prints as one line) — the checks live here, not in the verb;
* `to_argv(config)` spells it as arguments again, fields at their default left out (what `vptwin bench` runs
  and prints, and what a node process gets); `from_namespace(parse(to_argv(c))) == c`;
* `key_of(config)` is what it computes, as plain JSON: every field but those marked `how=True` (threads, a
  latent cache, the device: how it runs, not what it makes), which the bench's cache keys on; a field marked
  `keyed_when_set=True` (added after the bench's keys were stamped, its default computing what ran before it:
  the robot's options, the training precision) only when it is not at its default, so those keys stay valid.

The classes live beside this module, one module per verb module (`vptwin_rt/verbs/<area>.py` ->
`vptwin_rt/config/<area>.py`); `common` holds the shared groups and options.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

REQUIRED = dataclasses.MISSING  # an option without a default: `required=True` (or a positional)
_VALUE_ACTIONS = (None, "store", "append")  # actions that take a value (and so show a metavar)


def opt(*flags: str, default: Any = REQUIRED, help: str | None = None, how: bool = False, shown: bool = False,
        keyed_when_set: bool = False, **argparse_kwargs: Any):
    """A config field that is a command-line option (`"--seed"`) or a positional (`"logs"`, named as the field).

    `argparse_kwargs` go to `add_argument` as they are (type, choices, nargs, action, metavar, const); a list
    default becomes a tuple. `how=True`: how the step runs, not what it computes (left out of `key_of`).
    `shown=True`: `to_argv` spells it even at its default (a thread count: the logged command says how it ran,
    and the bench can set it for steps run side by side). `keyed_when_set=True`: in `key_of` only away from its
    default (a field whose default computes what the step computed before the field existed)."""
    if not flags:
        raise TypeError("opt() needs a flag or a positional name")
    meta = {"flags": flags, "help": help, "how": how, "shown": shown, "keyed_when_set": keyed_when_set,
            "argparse": argparse_kwargs}
    if isinstance(default, list):
        default = tuple(default)
    return dataclasses.field(default=default, metadata=meta)


def group(cls: type, keyed_when_set: bool = False, **help_format: str):
    """A field holding a shared options dataclass (its options appear here, in its field order); its help texts
    are `str.format` templates filled from `help_format` over the class's `HELP_FORMAT` (e.g. what the VLM
    backend does for this verb). `keyed_when_set`: as `opt`'s, for the whole group."""
    return dataclasses.field(default_factory=cls, metadata={"group": cls, "help_format": help_format,
                                                            "keyed_when_set": keyed_when_set})


def _cli_fields(cls: type):
    for f in dataclasses.fields(cls):
        if "group" in f.metadata or "flags" in f.metadata:
            yield f


def _is_positional(f: dataclasses.Field) -> bool:
    return not f.metadata["flags"][0].startswith("-")


def _default_dest(f: dataclasses.Field) -> str:
    return f.metadata["flags"][0].lstrip("-").replace("-", "_")


def add_arguments(parser: argparse.ArgumentParser, cls: type, help_format: Mapping[str, str] | None = None) -> None:
    """Add `cls`'s options to `parser`, in field order (groups inline)."""
    for f in _cli_fields(cls):
        if "group" in f.metadata:
            group_cls = f.metadata["group"]
            add_arguments(parser, group_cls, {**getattr(group_cls, "HELP_FORMAT", {}), **f.metadata["help_format"]})
            continue
        kwargs = dict(f.metadata["argparse"])
        help_text = f.metadata["help"]
        if help_text is not None:
            kwargs["help"] = help_text.format(**help_format) if help_format is not None else help_text
        if _is_positional(f):
            if f.metadata["flags"][0] != f.name:
                raise TypeError(f"{cls.__name__}.{f.name}: a positional is named as its field")
            if f.default is not REQUIRED:
                kwargs["default"] = list(f.default) if isinstance(f.default, tuple) else f.default
            parser.add_argument(f.name, **kwargs)
            continue
        kwargs["dest"] = f.name
        if f.name != _default_dest(f) and "metavar" not in kwargs and kwargs.get("action") in _VALUE_ACTIONS:
            kwargs["metavar"] = _default_dest(f).upper()  # as argparse would show it
        if f.default is REQUIRED:
            kwargs["required"] = True
        else:
            kwargs["default"] = list(f.default) if isinstance(f.default, tuple) else f.default
        parser.add_argument(*f.metadata["flags"], **kwargs)


def from_namespace(cls: type, ns: argparse.Namespace):
    """The config `cls` from parsed arguments (its `__post_init__` checks them)."""
    values = {}
    for f in _cli_fields(cls):
        if "group" in f.metadata:
            values[f.name] = from_namespace(f.metadata["group"], ns)
        else:
            value = getattr(ns, f.name)
            values[f.name] = tuple(value) if isinstance(value, list) else value
    return cls(**values)


def to_argv(config) -> list[str]:
    """`config` as command-line arguments (fields at their default left out)."""
    argv: list[str] = []
    for f in _cli_fields(type(config)):
        value = getattr(config, f.name)
        if "group" in f.metadata:
            argv += to_argv(value)
            continue
        if f.default is not REQUIRED and value == f.default and not f.metadata["shown"]:
            continue
        if value is None:
            continue
        kw, flag = f.metadata["argparse"], f.metadata["flags"][0]
        values = list(value) if isinstance(value, tuple | list) else [value]
        if _is_positional(f):
            argv += [str(v) for v in values]
        elif kw.get("action") == "store_true":
            argv += [flag] if value else []
        elif kw.get("action") is argparse.BooleanOptionalAction:
            argv += [flag if value else "--no-" + flag[2:]]
        elif kw.get("action") == "append":
            for v in values:
                argv += [flag, str(v)]
        elif kw.get("nargs") in ("+", "*"):
            argv += [flag, *map(str, values)]
        elif kw.get("nargs") == "?" and value == kw.get("const"):
            argv += [flag]
        else:
            argv += [flag, str(value)]
    return argv


def key_of(config) -> dict[str, Any]:
    """What `config` computes, as JSON-ready values: every field but the `how=True` ones (and the
    `keyed_when_set=True` ones at their default)."""
    out: dict[str, Any] = {}
    for f in _cli_fields(type(config)):
        value = getattr(config, f.name)
        if f.metadata.get("keyed_when_set") and value == _default(f):
            continue  # added after keys were stamped: at its default it changes no key
        if "group" in f.metadata:
            out[f.name] = key_of(value)
        elif not f.metadata["how"]:
            out[f.name] = _plain(value)
    return out


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def flag(cls: type, name: str) -> str:
    """The option `cls.name` is spelled as on the command line (for messages)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata["flags"][0]
    raise KeyError(name)
