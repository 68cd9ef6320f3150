"""The runtime nodes without a network, for tests of what an orchestrator does with them: `InProcessNodes` is a
`RuntimeClient` whose calls go to the nodes' own service handlers in this process, through the same request and
reply batches; `Bus` stands in for a `BusPublisher` and keeps every sample as the bus would carry it."""

from __future__ import annotations

from collections import Counter

from schemas import topics
from schemas.codec import decode
from tests.conftest import FakeBytes, FakeSample
from vptwin_rt.bus.session import Stamp, key_for, topic_of
from vptwin_rt.runtime.client import RuntimeClient


class Bus:
    """Every sample put, as a FakeSample of session `name` (key, payload, stamp)."""

    def __init__(self, name: str = "test") -> None:
        self.name = name
        self.samples: list[FakeSample] = []
        self._seq: Counter = Counter()

    def put(self, topic_name, schema_name, t_ns, payload, phase=""):
        stamp = Stamp(int(t_ns), self._seq[topic_name], "test", 1, phase)
        self._seq[topic_name] += 1
        self.samples.append(FakeSample(key_for(self.name, topic_name), FakeBytes(payload),
                                       FakeBytes(stamp.to_bytes())))

    def messages(self) -> list[tuple[str, int, object]]:
        """(topic, stamp time, decoded message) in publication order."""
        out = []
        for s in self.samples:
            name = topic_of(self.name, s.key_expr)
            out.append((name, Stamp.from_sample(s).t_ns, decode(topics.classify(name).schema_name,
                                                                s.payload.to_bytes(), name)))
        return out


class InProcessNodes(RuntimeClient):
    """`handlers`: service topic name -> the node's handler (request batch -> reply batch)."""

    def __init__(self, handlers) -> None:
        self.handlers, self.timeout_s = handlers, 60.0

    def call(self, node, service, payload):
        return self.handlers[service.name](payload)

    def close(self) -> None:
        pass


class OnDevice:
    """A model (a predictor or a policy) that computes on the CPU but says it runs on `device`, as a GPU node's
    model does: what a node's reply and the trial log say of it is tested on a machine without a GPU."""

    def __init__(self, model, device: str = "cuda:0") -> None:
        self.model, self.device = model, device

    def __getattr__(self, name: str):
        return getattr(self.model, name)
