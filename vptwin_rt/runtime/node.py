"""One runtime node as its own process: `python -m vptwin_rt.runtime.node KIND --name N --connect EP ...`.

The node connects to the hub (`vptwin up`'s router) as a Zenoh client, declares its service, then its
liveliness token (so "alive" means "ready to serve"), and serves until SIGTERM/SIGINT. Kinds:
  predictor  a queryable around any predictor plugin (`--predictor` spec: checkpoint dir, copy-last, ...)
  sim        the sim pool: a queryable in front of `--workers` worker processes (spawned, never forked)
  robot      a robot driver by name (`--robot proxy-real|piper|replay`, world/drivers.py) executing
             action chunks through the safety layer, publishing each step on the bus; SIGINT / SIGTERM or a
             message on /safety/estop stop it (hold, then disable)
  judge      a queryable around a planner backend's JUDGE (`--backend offline|openai ...`): stills and the
             seed-0 state of one candidate in, its verdict (and the VLM exchanges it took) out
  camera     OpenCV capture (`--camera`: a device index, a video file, a stream URL) publishing the camera
             channel at 15 Hz with capture times; frames the device drops are counted and recorded as gaps
  policy     a queryable around the open-loop policy (`--policy` checkpoint dir): an observation and its step
             in, the policy's action chunk out (`vptwin plan --planner open-loop --bus` closes the loop)
"""

from __future__ import annotations

import argparse
import signal
import sys
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import zenoh

from recorder.signals import critical, graceful_termination
from schemas import topics
from vptwin_rt.bus.play import BusPublisher
from vptwin_rt.bus.session import Inbox, key_for, open_session
from vptwin_rt.config import add_arguments, from_namespace
from vptwin_rt.config.up import KINDS as KINDS  # the node kinds, here where the supervisor has them from
from vptwin_rt.config.up import NodeConfig
from vptwin_rt.device import resolve_device
from vptwin_rt.errors import VPTwinError
from vptwin_rt.runtime.drivers import BusRig, robot_service
from vptwin_rt.runtime.services import serve_judge, serve_policy, serve_predict
from vptwin_rt.runtime.simpool import SimPool
from vptwin_rt.world.safety import EmergencyStop

IDLE_S = 0.1  # how often an idle robot node looks at its emergency stop and watchdog


@dataclass
class Node:
    session: zenoh.Session
    bus: str  # bus session name
    name: str
    tokens: list = field(default_factory=list)

    def ready(self) -> None:
        """Declare this node's liveliness token (only once its service is declared)."""
        self.tokens.append(self.session.liveliness().declare_token(key_for(self.bus, topics.node_token(self.name))))
        print(f"node {self.name} ready", file=sys.stderr, flush=True)

    def serve(self, service: topics.Topic, handle: Callable[[bytes], bytes], concurrency: int = 1,
              idle: Callable[[], None] | None = None) -> None:
        """Answer queries until interrupted, `concurrency` at a time; a rejected request gets an error reply.
        `idle` is called on this thread every IDLE_S while no query comes."""
        with Inbox(self.session, key_for(self.bus, service.name), 64, kind="queryable") as inbox, \
                ThreadPoolExecutor(max_workers=concurrency, thread_name_prefix=self.name) as pool:
            self.ready()
            while True:
                query = inbox.get(timeout=None if idle is None else IDLE_S)  # a signal still interrupts this wait
                if query is None:
                    idle()
                    continue
                if concurrency == 1:
                    _answer(query, handle)
                else:
                    pool.submit(_answer, query, handle)

    def close(self) -> None:
        for token in self.tokens:
            token.undeclare()


def _answer(query: zenoh.Query, handle: Callable[[bytes], bytes]) -> None:
    try:
        query.reply(query.key_expr, handle(query.payload.to_bytes() if query.payload else b""))
    except VPTwinError as exc:
        query.reply_err(str(exc))
    except Exception as exc:  # a bug is reported to the caller; the node keeps serving
        traceback.print_exc()
        query.reply_err(f"{type(exc).__name__}: {exc}")
    finally:
        query.drop()


def run_predictor(node: Node, c: NodeConfig) -> None:
    from vptwin_rt.planner.judge import load_judge_predictor  # lazy: cv2, mujoco

    predictor = load_judge_predictor(c.predictor, device=c.device)  # the node serves the planner's judge
    if getattr(predictor, "device", None) is not None:
        print(f"node {node.name}: {c.predictor} on {predictor.device}", file=sys.stderr, flush=True)
    node.serve(topics.PREDICT_SERVICE, lambda data: serve_predict(predictor, data, c.predictor))


def run_sim(node: Node, c: NodeConfig) -> None:
    with SimPool(c.workers) as pool:
        try:
            node.serve(topics.ROLLOUT_SERVICE, pool.run, concurrency=c.workers)
        except KeyboardInterrupt:
            if pool.failed:
                raise VPTwinError(f"sim pool: {pool.failed} died") from None
            raise


def run_robot(node: Node, c: NodeConfig) -> None:
    publisher = BusPublisher(node.session, node.bus, node.name)
    latch = EmergencyStop()
    rig = BusRig(node.session, node.bus, latch)
    service = None
    try:
        service = robot_service(c.robot, publisher, c.robot.safety.limits(), frames=rig.frames, confirm=rig.confirm,
                                estop=latch)
        node.serve(topics.ROBOT_SERVICE, service.handle, idle=service.poll)
    except KeyboardInterrupt as exc:
        if service is not None:
            with critical():  # a second signal waits until the robot is held and disabled
                service.emergency_stop(f"the node was interrupted ({exc or 'SIGINT'})")
        raise
    finally:
        rig.close()
        if service is not None:
            service.close()
        publisher.close()


def run_camera(node: Node, c: NodeConfig) -> None:
    from vptwin_rt.runtime.camera import CameraNode, open_camera  # lazy: cv2

    capture, from_file = open_camera(c.robot.camera)
    publisher = BusPublisher(node.session, node.bus, node.name)
    camera = CameraNode(capture, publisher, from_file=from_file)
    try:
        node.ready()
        camera.run()
        print(f"node {node.name}: end of {c.robot.camera}", file=sys.stderr, flush=True)
        signal.pause()  # the end of a file is no failure: the node stays up until it is stopped
    finally:
        print(f"node {node.name}: {camera.stats.summary()}", file=sys.stderr, flush=True)
        capture.release()
        publisher.close()


def run_judge(node: Node, c: NodeConfig) -> None:
    backend = c.vlm.planner_backend()
    node.serve(topics.JUDGE_SERVICE, lambda data: serve_judge(backend, data))


def run_policy(node: Node, c: NodeConfig) -> None:
    import torch  # lazy: torch

    from vptwin_rt.policy import checkpoint  # lazy: torch

    torch.set_num_threads(1)  # as `vptwin plan --planner open-loop` runs it in process
    model, manifest = checkpoint.load(c.policy, resolve_device(c.device))
    print(f"node {node.name}: {c.policy} on {model.device}", file=sys.stderr, flush=True)
    policy_id = checkpoint.policy_id(c.policy)
    node.serve(topics.POLICY_SERVICE, lambda data: serve_policy(model, manifest, policy_id, data))


RUN = {"predictor": run_predictor, "sim": run_sim, "robot": run_robot, "judge": run_judge,
       "camera": run_camera, "policy": run_policy}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="vptwin-node", description=__doc__.splitlines()[0])
    add_arguments(p, NodeConfig)
    args = p.parse_args(argv)
    try:
        c = from_namespace(NodeConfig, args)  # checks the name, the session name and the backend flags
        with graceful_termination(), open_session(connect=[c.connect], mode="client") as session:
            node = Node(session, c.session, c.name)
            try:
                RUN[c.kind](node, c)
            except KeyboardInterrupt:
                pass
            finally:
                node.close()
    except (VPTwinError, ValueError) as exc:
        print(f"node {args.name}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
