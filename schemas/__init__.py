"""The log format, the bottom layer (docs/layers.md): typed channel definitions (protobuf schemas, `foxglove.*`
where a standard exists, `vptwin.v1.*` otherwise), the one topic registry (`schemas.topics`), the records the
steps hand each other (`schemas.records`), the columns of the databases they write (`schemas.tables`), the file
names of the logs, the one codec of their messages (`schemas.codec`), MCAP framing (`schemas.framing`) and the
log's error types (`schemas.errors`). Nothing here imports any other part of the project."""
