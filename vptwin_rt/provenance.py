"""Which code made an artifact: the package version and, in a git checkout, its commit.

`vptwin bench` stamps every step with it, because a step's key covers its parameters and inputs but not the
code that ran (a changed verb leaves its finished steps done), so the report can say when a run's steps came
from more than one version.
"""

from __future__ import annotations

import functools
import subprocess
from importlib import metadata
from pathlib import Path

DISTRIBUTION = "vptwin-rt"


@functools.cache
def code_version() -> str:
    """"0.1.0", or "0.1.0+g1a2b3c4" in a git checkout ("+g1a2b3c4.dirty" with uncommitted changes to it)."""
    try:
        version = metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        version = "unknown"
    root = Path(__file__).resolve().parent.parent
    try:
        top, commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel", "--short=7", "HEAD"],
                                     capture_output=True, text=True, timeout=10, check=True).stdout.split()
        if Path(top).resolve() != root:
            return version  # installed inside somebody else's repository: its commit is not ours
        changed = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                 capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, ValueError, subprocess.SubprocessError):
        return version  # not a git checkout (an installed wheel), or no git
    return f"{version}+g{commit}" + (".dirty" if changed else "")
