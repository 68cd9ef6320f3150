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


def _package_root() -> Path:
    return Path(__file__).resolve().parent.parent


def source_manifest(files: Iterable[str] | None = None) -> dict[str, str]:
    """{path relative to the checkout: the first 16 hex of its sha256} for `files` (default: every file of the
    package trees), so two manifests say which files two code versions differ in."""
    root = _package_root()
    if files is None:
        files = [p.relative_to(root).as_posix() for name in PACKAGE_TREES if (root / name).is_dir()
                 for p in (root / name).rglob("*") if p.is_file() and "__pycache__" not in p.parts
                 and p.suffix not in (".pyc", ".pyo")]
    return {f: hashlib.sha256((root / f).read_bytes()).hexdigest()[:16] for f in sorted(files)}


def import_closure(modules: Iterable[str]) -> list[str]:
    """The files of the package trees that `modules` import, directly or through each other, at module level
    or inside a function (read from the source, nothing is imported), with the packages' `__init__.py` files,
    any data file beside a module and the packages read with `importlib.resources.files`: what runs when those
    modules run. A module named only in a string (the CLI's verb list) is not followed."""
    import ast

    root = _package_root()

    def file_of(name: str) -> Path | None:
        parts = name.split(".")
        if parts[0] not in PACKAGE_TREES:
            return None
        for candidate in (root.joinpath(*parts).with_suffix(".py"), root.joinpath(*parts, "__init__.py")):
            if candidate.is_file():
                return candidate
        return None

    seen: set[Path] = set()
    todo = [f for f in (file_of(m) for m in modules) if f is not None]
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        package = path.relative_to(root).parent
        while package.parts:  # importing a.b.c runs a/__init__.py and a/b/__init__.py first
            init = root / package / "__init__.py"
            if init.is_file() and init not in seen:
                todo.append(init)
            package = package.parent
        this = ".".join(path.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
        for node in ast.walk(ast.parse(path.read_bytes(), filename=str(path))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # a relative import, from this module's package
                    anchor = this.split(".") if path.name == "__init__.py" else this.split(".")[:-1]
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                names = [base] + [f"{base}.{a.name}" for a in node.names]  # `from a import b`: b may be a module
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "files"
                  and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
                # `importlib.resources.files("pkg")`: the package's data files (prompts) are read, not imported
                folder = root.joinpath(*node.args[0].value.split("."))
                if node.args[0].value.split(".")[0] in PACKAGE_TREES and folder.is_dir():
                    seen.update(p for p in folder.iterdir() if p.is_file() and p.suffix not in (".pyc", ".pyo"))
            for name in names:
                found = file_of(name)
                if found is not None and found not in seen:
                    todo.append(found)
    data = {p for f in seen for p in f.parent.iterdir()
            if p.is_file() and p.suffix in (".json", ".txt", ".md") and f.parent != root}
    return sorted(p.relative_to(root).as_posix() for p in seen | data)
