"""Error types a caller can catch; the CLI turns each into one clear line and exit code 1."""


class VPTwinError(Exception):
    """A user-facing problem: bad input, a missing file, a wrong shape. str(e) is the whole message."""


class LogFormatError(VPTwinError):
    """A file is not a readable VPTwin MCAP log (random bytes, truncated, foreign, empty)."""


class SchemaError(VPTwinError):
    """A message does not match its channel's schema or the log's invariants."""


class MissingWeightsError(VPTwinError):
    """Pretrained weights a metric needs are not on disk (they are never downloaded)."""


class BadNameError(VPTwinError):
    """A name the user chose (a prediction stream) cannot become a topic or file name."""


class NodeDied(VPTwinError):
    """A runtime node stopped (crashed, killed) while it was needed; str(e) names it."""

    def __init__(self, node: str, detail: str = "") -> None:
        super().__init__(f"runtime node {node!r} died" + (f" ({detail})" if detail else ""))
        self.node = node
