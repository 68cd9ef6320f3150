"""Typed channel definitions: protobuf schemas (`foxglove.*` where a standard exists, `vptwin.v1.*` otherwise)
and the one topic registry (`schemas.topics`)."""
