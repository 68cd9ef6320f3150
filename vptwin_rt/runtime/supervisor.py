"""`vptwin up`: the hub (a Zenoh router on loopback) and the runtime nodes, each its own OS process; or, with
`connect`, the nodes joined to a hub another machine runs (a GPU machine's predictor node, say).

The supervisor waits for every node's liveliness token, then reports each node that exits without being
asked to, by name, as soon as its process ends (a thread waits on each process: no polling).
"""

from __future__ import annotations

import os
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from recorder.signals import critical
from schemas import topics
from vptwin_rt.bus.session import check_wire_name, key_for, open_session, topic_of
from vptwin_rt.errors import NodeDied, VPTwinError
from vptwin_rt.runtime.node import KINDS

REPO = Path(__file__).resolve().parents[2]
STOP_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class NodeSpec:
    name: str
    kind: str
    options: tuple[str, ...] = ()  # extra arguments of `vptwin_rt.runtime.node`
    stdin: bool = False  # the node reads this terminal (an operator's answers), else nothing


def parse_nodes(text: str, predictor: str = "copy-last", workers: int = 1, judge: tuple[str, ...] = (),
                robot: tuple[str, ...] = (), camera: str = "0", operator: bool = False,
                policy: str | None = None, device: str = "cpu") -> list[NodeSpec]:
    """`predictor,sim` or `name=kind,...` into node specs; `judge`, `robot`: the judge nodes' backend arguments,
    the robot nodes' driver and safety arguments; `camera`: the camera nodes' source; `operator`: the robot
    nodes read the terminal (a real rig's operator confirms each layout there); `policy`: the policy nodes'
    checkpoint; `device`: the predictor and policy nodes'."""
    specs = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, _, kind = item.partition("=")
        kind = kind or name
        if kind not in KINDS:
            raise VPTwinError(f"node kind {kind!r} is not one of {', '.join(KINDS)}")
        if kind == "policy" and not policy:
            raise VPTwinError("a policy node needs --policy DIR (a `vptwin train-policy` checkpoint)")
        options = {"predictor": ("--predictor", predictor, "--device", device), "sim": ("--workers", str(workers)),
                   "judge": tuple(judge), "robot": tuple(robot), "camera": ("--camera", camera),
                   "policy": ("--policy", str(policy), "--device", device)}[kind]
        specs.append(NodeSpec(topics.check_name(check_wire_name(name, "node name")), kind, options,
                              stdin=operator and kind == "robot"))
    if not specs or len({s.name for s in specs}) != len(specs):
        raise VPTwinError(f"--nodes {text!r}: give at least one node, each name once")
    return specs


def connect_endpoint(listen: str) -> str:
    """Where a local node connects to reach a hub listening on `listen` (a wildcard host means loopback)."""
    return re.sub(r"^(tcp|udp)/(0\.0\.0\.0|\[::\])", r"\1/127.0.0.1", listen)


@dataclass
class Runtime:
    hub: zenoh.Session
    bus: str
    endpoint: str
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    events: queue.Queue = field(default_factory=queue.Queue)  # (node name, exit code) as nodes end
    stopping: bool = False

    def start(self, spec: NodeSpec) -> None:
        cmd = [sys.executable, "-m", "vptwin_rt.runtime.node", spec.kind, "--name", spec.name,
               "--connect", self.endpoint, "--session", self.bus, *spec.options]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
        proc = subprocess.Popen(cmd, env=env, stdin=None if spec.stdin else subprocess.DEVNULL)
        self.procs[spec.name] = proc
        threading.Thread(target=lambda: self.events.put((spec.name, proc.wait())), daemon=True).start()

    def wait_ready(self, names: list[str], timeout_s: float) -> None:
        """Until every node's token is up; a node that exits first is reported by name."""
        waiting = set(names)
        # a handful of token changes: a callback into a queue gives get(timeout) (an Inbox's waker cannot send
        # a liveliness change to itself)
        tokens: queue.Queue = queue.Queue()
        sub = self.hub.liveliness().declare_subscriber(key_for(self.bus, topics.node_tokens()), tokens.put,
                                                       history=True)
        try:
            deadline = time.monotonic() + timeout_s
            while waiting:
                self._raise_if_died()
                left = deadline - time.monotonic()
                try:
                    sample = tokens.get(timeout=max(0.0, min(0.5, left)))  # short: also notices an exit
                except queue.Empty:
                    sample = None
                if sample is not None and sample.kind == zenoh.SampleKind.PUT:
                    waiting.discard(topics.node_of_token(topic_of(self.bus, str(sample.key_expr))))
                if left <= 0 and waiting:
                    raise VPTwinError(f"runtime node(s) {', '.join(sorted(waiting))} not ready after {timeout_s:g} s")
        finally:
            sub.undeclare()

    def _raise_if_died(self) -> None:
        try:
            name, code = self.events.get_nowait()
        except queue.Empty:
            return
        raise NodeDied(name, f"exit code {code}")

    def next_death(self, timeout_s: float | None) -> tuple[str, int] | None:
        """The next node to end (name, exit code), or None after `timeout_s`."""
        try:
            return self.events.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def stop(self) -> None:
        """SIGTERM every node, SIGKILL what has not ended after STOP_TIMEOUT_S. A second Ctrl-C or SIGTERM
        waits until this is done (it used to cut the loop short and leave nodes running)."""
        self.stopping = True
        with critical():
            for proc in self.procs.values():
                if proc.poll() is None:
                    proc.terminate()
            for proc in self.procs.values():
                try:
                    proc.wait(timeout=STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


@contextmanager
def runtime(specs: list[NodeSpec], listen: list[str] | None, bus: str = "default",
            ready_timeout_s: float = 300.0, connect: str | None = None) -> Iterator[Runtime]:
    """The hub listening on `listen`, or with `connect` the hub at that endpoint (this process then joins it as a
    client, to see the nodes' tokens), with every node started and ready; the nodes stopped on exit."""
    check_wire_name(bus, "bus session name")
    hub_session = open_session(connect=[connect], mode="client") if connect else open_session(listen=listen,
                                                                                            mode="router")
    with hub_session as hub:
        rt = Runtime(hub, bus, connect or connect_endpoint(listen[0]))
        try:
            for spec in specs:
                rt.start(spec)
            rt.wait_ready([s.name for s in specs], ready_timeout_s)
            yield rt
        finally:
            rt.stop()
