"""Which code made an artifact: the package version and a hash of the source that runs.

`vptwin bench` stamps every step with it, because a step's key covers its parameters and inputs but not the
code that ran (a changed verb leaves its finished steps done), so the report can say when a run's steps came
from more than one version. The version is a hash of the files of the five package trees (not `results/`,
`docs/` or the tests: committing a result or editing a page changes no version) and of the installed versions of
the libraries that compute results, so two checkouts that would compute the same bytes name the same version
whatever their commits, and an installed wheel names one too.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path

DISTRIBUTION = "vptwin-rt"
PACKAGE_TREES = ("schemas", "recorder", "replay", "evaluator", "vptwin_rt")  # what `pyproject.toml` installs
# The libraries whose version can move a result: the simulation (mujoco, pin, usd-core), the numerics (numpy,
# scipy, torch), the image ops (opencv, torchvision) and the metrics (torchmetrics, torch-fidelity).
COMPUTING_LIBRARIES = ("numpy", "scipy", "torch", "torchvision", "mujoco", "pin", "usd-core",
                       "opencv-python-headless", "torchmetrics", "torch-fidelity")


def library_versions(names: Iterable[str] = COMPUTING_LIBRARIES) -> dict[str, str]:
    """{distribution: installed version, or "absent"}."""
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def tree_hash(roots: Iterable[Path]) -> str:
    """sha256 over every file under `roots` (its path relative to its root's parent, then its bytes), in sorted
    order; compiled caches left out."""
    digest = hashlib.sha256()
    for root in roots:
        root = Path(root)
        files = sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                       and p.suffix not in (".pyc", ".pyo"))
        for path in files:
            name = path.relative_to(root.parent).as_posix().encode()
            data = path.read_bytes()
            digest.update(b"%d:%s%d:" % (len(name), name, len(data)))
            digest.update(data)
    return digest.hexdigest()


@functools.cache
def code_version() -> str:
    """"0.1.0+src.<12 hex>": the package version and the hash of the package trees and the computing
    libraries' versions."""
    try:
        version = metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        version = "unknown"
    here = Path(__file__).resolve().parent.parent
    source = tree_hash(here / name for name in PACKAGE_TREES if (here / name).is_dir())
    digest = hashlib.sha256(json.dumps({"source": source, "libraries": library_versions()}, sort_keys=True).encode())
    return f"{version}+src.{digest.hexdigest()[:12]}"
