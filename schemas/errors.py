"""The error types of the log layer: what reading, writing or naming a log raises. The CLI turns each into one
clear line and exit code 1; `vptwin_rt.errors` re-exports them beside the errors of the layers above."""


class VPTwinError(Exception):
    """A user-facing problem: bad input, a missing file, a wrong shape. str(e) is the whole message."""


class LogFormatError(VPTwinError):
    """A file is not a readable VPTwin MCAP log (random bytes, truncated, foreign, empty)."""


class SchemaError(VPTwinError):
    """A message does not match its channel's schema or the log's invariants."""


class BadNameError(VPTwinError):
    """A name the user chose (a prediction stream) cannot become a topic or file name."""
