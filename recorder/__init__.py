"""Writing typed MCAP logs: the crash-safe episode writer, signal handling, recovery and importers."""

from recorder.signals import graceful_termination
from recorder.writer import CHUNK_SIZE, EpisodeWriter, partial_path

__all__ = ["CHUNK_SIZE", "EpisodeWriter", "graceful_termination", "partial_path"]
