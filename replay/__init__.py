"""Reading logs and replaying episodes through predictor plugins."""

from replay.log import EpisodeLog, Window, expand_logs, iter_episodes, open_log

__all__ = ["EpisodeLog", "Window", "expand_logs", "iter_episodes", "open_log"]
