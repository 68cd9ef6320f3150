"""Error types a caller can catch; the CLI turns each into one clear line and exit code 1.

The log layer's own (`VPTwinError`, `LogFormatError`, `SchemaError`, `BadNameError`) are defined in
`schemas.errors`, at the bottom, and re-exported here: one definition, importable from either place."""

from schemas.errors import BadNameError, LogFormatError, SchemaError, VPTwinError

__all__ = ["BadNameError", "LogFormatError", "MissingWeightsError", "NodeDied", "SchemaError", "VPTwinError"]


class MissingWeightsError(VPTwinError):
    """Pretrained weights a metric needs are not on disk (they are never downloaded)."""


class NodeDied(VPTwinError):
    """A runtime node stopped (crashed, killed) while it was needed; str(e) names it."""

    def __init__(self, node: str, detail: str = "") -> None:
        super().__init__(f"runtime node {node!r} died" + (f" ({detail})" if detail else ""))
        self.node = node
