"""The bench's executor: runs a list of steps, each a `vptwin ...` command, with the content cache deciding which are
done (`cache`), `--jobs` running the concurrent ones side by side in processes, and interrupted steps resumed
(training from its checkpoint, per-episode steps from the episodes they finished).

It knows nothing of what the steps are: `protocol.Bench` says which steps to run, from which configs.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from vptwin_rt.bench.cache import Cache, Item, Stamp, step_key
from vptwin_rt.cli import main as cli_main
from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import atomic_write_text, content_key
from vptwin_rt.provenance import code_version


@dataclass
class Step:
    """One `vptwin` command of the pipeline.

    Plain steps: `inputs()` gives the content hashes the key covers, `argv(None)` the command, `outputs()` the
    files it wrote. Per-episode steps: `items()` gives {item id: (its inputs, its output finder)}; `argv(ids)`
    is the command for those items only, so a changed episode redoes its own item and nothing else.
    """

    id: str
    title: str
    params: dict
    argv: Callable[[list[str] | None], list[str]]
    inputs: Callable[[], dict[str, str]] = lambda: {}
    outputs: Callable[[], list[Path]] = lambda: []
    items: Callable[[], dict[str, tuple[dict[str, str], Callable[[], list[Path]]]]] | None = None
    source: bool = False  # outputs are the bench's data (recorded logs): a changed one feeds later steps
    model_step: str | None = None  # per-episode replays: the training step whose key enters every item's key
    needs: tuple[str, ...] = ()  # the steps whose keys `inputs` reads (with --jobs: it starts after them)
    concurrent: bool = False  # may run in a subprocess beside its neighbours (`--jobs`; training, planning)
    # Training: the steps an interrupted run of it left to go on from (`--resume`; 0: start afresh)
    resumable: Callable[[], int] | None = None
    reads_steps: bool = False  # it reads the run's step list (the report): written just before it runs


@dataclass
class StepReport:
    number: int
    id: str
    title: str
    command: str
    status: str  # "cached" | "ran" | "empty" | "planned"
    seconds: float  # wall time of the step's last real run (from its stamp when cached)
    redone: int | None = None  # per-episode steps: items run this time
    items: int | None = None
    share: float | None = None  # its share of the run's wall time when it ran beside others (see Stamp.share)
    code: str = ""  # the code version that made its outputs (Stamp.code)

    def to_json(self) -> dict:
        return {"number": self.number, "id": self.id, "title": self.title, "command": self.command,
                "seconds": round(self.seconds, 1), "share": round(self.seconds if self.share is None else
                                                                  self.share, 1), "items": self.items,
                "code": self.code}


@dataclass
class BenchResult:
    steps: list[StepReport] = field(default_factory=list)
    seconds: float = 0.0


def _shown(path: Path) -> str:
    """A path as the commands spell it: relative to the working directory (the bench's output folder)."""
    text = os.path.relpath(path)
    return text if not text.startswith("../..") else str(path)


class Executor:
    """Runs `steps()` in the output folder `root` (see module doc); a subclass says what the steps are."""

    def __init__(self, root: Path, *, echo: Callable[[str], None] = print,
                 call: Callable[[list[str]], int] | None = None, threads: int | None = None, jobs: int = 1,
                 spawn: Callable[[list[str], Path], subprocess.Popen] | None = None) -> None:
        self.root = Path(root).absolute()  # the steps run with this as the working directory (see run)
        self.echo = echo
        self.jobs = jobs  # concurrent steps run this many at a time, each in its own process
        # torch threads (`--threads`) of a step that runs alone, and of one of `jobs` concurrent ones
        self.threads = threads or os.cpu_count() or 1
        self.job_threads = threads or max(1, (os.cpu_count() or 1) // jobs)
        self.call = call  # runs one `vptwin` argv and returns its exit code (default: the CLI, in process)
        self.spawn = spawn or _spawn  # starts one `vptwin` argv as a process writing to a log (--jobs)
        self.cache = Cache(self.root)
        self.keys: dict[str, str] = {}  # step id -> key, as the steps are reached

    def steps(self) -> list[Step]:
        raise NotImplementedError

    @property
    def steps_file(self) -> Path:
        return self.root / "bench_steps.json"  # the steps' commands and wall times, read by the report

    # -- running -----------------------------------------------------------------------------------------------
    def run(self, dry_run: bool = False) -> BenchResult:
        main = self.call or cli_main
        started = time.monotonic()
        result = BenchResult()
        self.root.mkdir(parents=True, exist_ok=True)
        # Every command runs in the output folder and names its files relative to it, so the commands, and the
        # keys made from them, are the same wherever the bench is started from.
        here = os.getcwd()
        os.chdir(self.root)
        try:
            self.echo(f"(commands run in {self.root})")
            steps = self.steps()
            number = 0
            while number < len(steps):
                step = steps[number]
                if step.concurrent and self.jobs > 1 and not dry_run:
                    block = number
                    while block < len(steps) and steps[block].concurrent:
                        block += 1
                    result.steps += self._run_concurrent(number + 1, len(steps), steps[number:block])
                    number = block
                    continue
                if step.reads_steps and not dry_run:
                    self._write_steps(result.steps)
                result.steps.append(self._run_step(number + 1, len(steps), step, main, dry_run))
                number += 1
        finally:
            os.chdir(here)
        result.seconds = time.monotonic() - started
        return result

    def _write_steps(self, reports: list[StepReport]) -> None:
        """The step list the report shows; left alone when unchanged (a cached run rewrites nothing)."""
        text = json.dumps([r.to_json() for r in reports], indent=1)
        path = self.steps_file
        if not path.is_file() or path.read_text() != text:
            atomic_write_text(path, text)

    def _run_step(self, number: int, total: int, step: Step, main, dry_run: bool) -> StepReport:
        head = f"\n== [{number}/{total}] {step.title}"
        if dry_run:
            command = "vptwin " + shlex.join(self._dry_argv(step))
            self.echo(f"{head}\n$ {command}")
            return StepReport(number, step.id, step.title, command, "planned", 0.0)
        if step.items is None:
            return self._run_plain(number, head, step, main)
        return self._run_items(number, head, step, main)

    def _dry_argv(self, step: Step) -> list[str]:
        try:
            return step.argv(None) if step.items is None else step.argv([]) + ["<episodes>"]
        except KeyError:
            return [step.id, "<after the steps before it>"]

    def _run_plain(self, number: int, head: str, step: Step, main) -> StepReport:
        key, argv, cached = self._plain_start(number, head, step)
        if cached is not None:
            return cached
        seconds = self._call(main, argv, number)
        self.echo(f"   ({seconds:.1f} s)")
        return self._plain_finish(number, step, key, argv, seconds)

    def _plain_start(self, number: int, head: str, step: Step,
                     threads: int | None = None) -> tuple[str, list[str], StepReport | None]:
        """Print the step's command (run with `threads` torch threads when given); (key, argv, its report when
        it is already done)."""
        key = step_key(step.params, step.inputs())
        argv = step.argv(None) if threads is None else _with_threads(step.argv(None), threads)
        command = "vptwin " + shlex.join(argv)
        self.echo(f"{head}\n$ {command}")
        stamp = self.cache.read(step.id) if step.source else self.cache.done(step.id, key)
        if stamp is not None and stamp.key == key and (not step.source or all(
                (self.root / n).is_file() for n in stamp.outputs)):
            self.keys[step.id] = key if not step.source else content_key(
                {"key": key, "outputs": self.cache.hashes(step.outputs())})
            self.echo("   cached")
            # the command that ran, beside its wall time (it may differ in how: --threads)
            return key, argv, StepReport(number, step.id, step.title, stamp.command or command, "cached",
                                         stamp.seconds, share=stamp.share, code=stamp.code)
        if step.resumable is not None:
            # A run of this step under this key was cut short: go on from its last checkpoint (training resumes
            # to the same weights as a run in one go), instead of training from the start again.
            done = self.cache.read_pending(step.id).get("items", {}).get("step") == key and step.resumable()
            if done:
                argv = [*argv, "--resume"]
                self.echo(f"   an interrupted run of this step left {done} steps: resuming from them")
            self.cache.write_pending(step.id, {"step": key})
        return key, argv, None

    def _plain_finish(self, number: int, step: Step, key: str, argv: list[str], seconds: float,
                      share: float | None = None) -> StepReport:
        command = "vptwin " + shlex.join(argv)
        outputs = self.cache.hashes(step.outputs())
        self.cache.write(Stamp(step.id, key, outputs, {}, seconds, command, share, code_version()))
        self.cache.clear_pending(step.id)
        self.keys[step.id] = content_key({"key": key, "outputs": outputs}) if step.source else key
        return StepReport(number, step.id, step.title, command, "ran", seconds, share=share, code=code_version())

    def _run_concurrent(self, first: int, total: int, block: list[Step]) -> list[StepReport]:
        """Run a block of concurrent steps up to `jobs` at a time, each in its own process whose output goes to
        `.bench/logs/<step>.log`; a step starts once the steps it needs are done, in the block's order. Each
        step's `share` of the wall time splits every interval equally among the steps running in it, so the
        shares of a block add up to the time it took. When a step fails no new one starts; the running ones
        finish (their work is kept), then the failure is raised."""
        reports: dict[int, StepReport] = {}
        failure: str | None = None
        pending = list(enumerate(block, start=first))
        running: dict[int, tuple[Step, str, list[str], subprocess.Popen, float, Path]] = {}
        shares: dict[int, float] = {}
        last = time.monotonic()
        try:
            while (pending and failure is None) or running:
                for number, step in list(pending if failure is None else []):
                    if len(running) >= self.jobs:
                        break
                    if any(n not in self.keys for n in step.needs):
                        continue
                    pending.remove((number, step))
                    # a step nothing else can run beside (stage 1, which every stage 2 needs) takes every core
                    alone = not running and not any(all(n in self.keys for n in o.needs) for _, o in pending)
                    key, argv, cached = self._plain_start(number, f"\n== [{number}/{total}] {step.title}", step,
                                                          self.threads if alone else self.job_threads)
                    if cached is not None:
                        reports[number] = cached
                        continue
                    log = self.cache.dir / "logs" / f"{step.id.replace('/', '__')}.log"
                    log.parent.mkdir(parents=True, exist_ok=True)
                    running[number] = (step, key, argv, self.spawn(argv, log), time.monotonic(), log)
                    shares[number] = 0.0
                    self.echo(f"   started beside {len(running) - 1} other step(s); output: {_shown(log)}")
                if not running:
                    if pending:  # cannot happen with needs inside the block or before it; a bug if it does
                        raise VPTwinError(f"bench step {pending[0][1].id}: waits for a step that never ran")
                    break
                time.sleep(0.2)
                now = time.monotonic()
                for number in running:
                    shares[number] += (now - last) / len(running)
                last = now
                for number, (step, key, argv, proc, began, log) in list(running.items()):
                    code = proc.poll()
                    if code is None:
                        continue
                    del running[number]
                    if code != 0:
                        tail = _last_line(log)
                        failure = failure or (f"step {number} (`vptwin {argv[0]}`) failed with exit code {code}"
                                              f"{': ' + tail if tail else ''} (its output: {_shown(log)})")
                        if running:
                            self.echo(f"\n{failure}; waiting for the {len(running)} running step(s) to finish")
                        continue
                    seconds = now - began
                    reports[number] = self._plain_finish(number, step, key, argv, seconds, shares[number])
                    self.echo(f"\n== [{number}/{total}] {step.title}: done ({seconds:.1f} s)")
        finally:  # an interrupt (or a bug) stops the children too
            for _step, _key, _argv, proc, _began, _log in running.values():
                proc.terminate()
                proc.wait()
        if failure is not None:
            raise VPTwinError(failure)
        return [reports[n] for n in sorted(reports)]

    def _run_items(self, number: int, head: str, step: Step, main) -> StepReport:
        items = step.items()
        extra = {"model": self.keys[step.model_step]} if step.model_step else {}
        keys = {i: step_key(step.params, {**inputs, **extra}) for i, (inputs, _) in items.items()}
        key = content_key({"params": step.params, "items": keys})
        full = "vptwin " + shlex.join(step.argv(list(items)))
        old = self.cache.read(step.id)
        stale = self.cache.stale_items(step.id, keys)
        recovered = self.cache.recover_pending(step.id, {i: keys[i] for i in stale},
                                               {i: items[i][1]() for i in stale})
        if recovered:  # finished by a run that was cut short: stamp them now, make only the rest
            made = {**(old.items if old is not None else {}), **recovered}
            old = Stamp(step.id, "", {}, made, old.seconds if old is not None else 0.0, full,
                        code=_versions(old.code if old is not None and old.items else None,
                                       self.cache.read_pending(step.id).get("code") or "unrecorded"))
            self.cache.write(old)
            stale = [i for i in stale if i not in recovered]
        if not items:
            self.echo(f"{head}\n$ {full}\n   no episodes for this step")
            self.cache.write(Stamp(step.id, key, {}, {}, 0.0, full, code=code_version()))
            self.keys[step.id] = key
            return StepReport(number, step.id, step.title, full, "empty", 0.0, 0, 0, code=code_version())
        if not stale and old is not None:
            self.cache.clear_pending(step.id)
            self.echo(f"{head}\n$ {full}\n   cached ({len(items)} episodes)")
            if old.key != key:  # items removed (an episode no longer exists): record the new set
                old = Stamp(step.id, key, {}, {i: old.items[i] for i in keys}, old.seconds, full, code=old.code)
                self.cache.write(old)
            self.keys[step.id] = key
            return StepReport(number, step.id, step.title, full, "cached", old.seconds, 0, len(items), code=old.code)
        argv = step.argv(stale)
        command = "vptwin " + shlex.join(argv)
        self.echo(f"{head}\n$ {command}")
        if recovered:
            self.echo(f"   {len(recovered)} episodes finished by an interrupted run are kept")
        self.cache.write_pending(step.id, {i: keys[i] for i in stale})
        seconds = self._call(main, argv, number)
        kept = {i: old.items[i] for i in keys if old is not None and i in old.items and i not in stale}
        code = _versions(old.code if kept else None, code_version())
        for i in stale:
            kept[i] = Item(keys[i], self.cache.hashes(items[i][1]()))
        self.cache.write(Stamp(step.id, key, {}, {i: kept[i] for i in keys}, seconds, full, code=code))
        self.cache.clear_pending(step.id)
        self.keys[step.id] = key
        self.echo(f"   ({seconds:.1f} s; {len(stale)} of {len(items)} episodes)")
        return StepReport(number, step.id, step.title, full, "ran", seconds, len(stale), len(items), code=code)

    @staticmethod
    def _call(main, argv: list[str], number: int) -> float:
        started = time.monotonic()
        code = main(argv)
        if code != 0:
            raise VPTwinError(f"step {number} (`vptwin {argv[0]}`) failed with exit code {code}")
        return time.monotonic() - started


def _versions(kept: str | None, now: str) -> str:
    """A per-episode step's code versions: `now`'s, and those of the episodes an earlier run made that it kept
    (`kept`: their stamp's versions; "" from before versions were recorded; None when it kept none)."""
    earlier = set() if kept is None else {v.strip() for v in kept.split(",")} if kept else {"unrecorded"}
    return ", ".join(sorted(earlier | {now}))


def _spawn(argv: list[str], log: Path) -> subprocess.Popen:
    """`vptwin <argv>` as a child process of this Python, in the working directory, writing to `log`."""
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "vptwin_rt.cli", *argv], stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def _with_threads(argv: list[str], threads: int) -> list[str]:
    """`argv` with its `--threads` value set to `threads` (unchanged when it has none)."""
    if "--threads" not in argv:
        return argv
    at = argv.index("--threads") + 1
    return [*argv[:at], str(threads), *argv[at + 1:]]


def _last_line(log: Path) -> str:
    """The last non-empty line of a step's log (the CLI's one-line error, when it failed cleanly)."""
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""

