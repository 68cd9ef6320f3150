"""The artifact registry: the only place a log file's name is spelled (topics.py is the one for topic names).

| file | what | written by |
| --- | --- | --- |
| `<episode>.mcap` | an episode log | `record`, `import`, `bus record` |
| `<episode>.rollouts-<setting>.mcap` | its rollout bank, next to it | `rollouts` |
| `<episode_id>.pred-<name>.mcap` | a prediction stream, in the replay `--out` folder | `replay` |
| `<episode>.failure-<mode>.mcap` | a counterfactual failure episode, in the `--out` folder | `failures` |
| `<any of these>.partial` | being written, not published (a crash or an interrupt leaves it) | every writer |

`classify_path` maps a file name back to its kind, so no module tests for a marker on its own.
"""

from __future__ import annotations

from pathlib import Path

from schemas import topics

LOG_SUFFIX = ".mcap"
BANK_MARK = ".rollouts-"
PREDICTION_MARK = ".pred-"
FAILURE_MARK = ".failure-"
PARTIAL_SUFFIX = ".partial"  # also reports, plots and USD twins while they are written (vptwin_rt.files)

KINDS: tuple[str, ...] = ("episode", "rollouts", "predictions", "failure", "partial")


def stem(path: Path) -> str:
    """The file name without `.mcap`."""
    return Path(path).name.removesuffix(LOG_SUFFIX)


def bank_path(log_path: Path, setting: str) -> Path:
    return Path(log_path).with_name(f"{stem(log_path)}{BANK_MARK}{setting}{LOG_SUFFIX}")


def bank_source(bank: Path) -> Path:
    """The episode log a rollout bank was built from (next to it)."""
    return Path(bank).with_name(Path(bank).name.split(BANK_MARK)[0] + LOG_SUFFIX)


def prediction_path(out_dir: Path, episode_id: str, name: str) -> Path:
    return Path(out_dir) / f"{episode_id}{PREDICTION_MARK}{topics.check_name(name)}{LOG_SUFFIX}"


def failure_path(out_dir: Path, source: Path, mode: str) -> Path:
    return Path(out_dir) / f"{stem(source)}{FAILURE_MARK}{mode}{LOG_SUFFIX}"


def partial_path(path: Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + PARTIAL_SUFFIX)


def classify_path(path: Path) -> str:
    """Which of `KINDS` a log file is, from its name alone."""
    name = Path(path).name
    if name.endswith(PARTIAL_SUFFIX):
        return "partial"
    if PREDICTION_MARK in name:
        return "predictions"
    if BANK_MARK in name:
        return "rollouts"
    if FAILURE_MARK in name:
        return "failure"
    return "episode"


def is_derived(path: Path) -> bool:
    """Rollout banks, predictions and failure episodes (and unfinished files): not episodes to derive from."""
    return classify_path(path) != "episode"
