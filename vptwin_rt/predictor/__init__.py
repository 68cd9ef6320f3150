"""VPTwin-Core: the two-stage simulation-conditioned video predictor, its action-only (IWS) baseline, the
reference predictors, training from logs, and the plugin interface the replay tool calls."""

from vptwin_rt.predictor.config import CONFIGS, PaperConfig, PredictorConfig, TinyConfig, make_config
from vptwin_rt.predictor.interface import PredictionRequest, Predictor, load_predictor

__all__ = ["CONFIGS", "PaperConfig", "PredictorConfig", "TinyConfig", "make_config", "PredictionRequest",
           "Predictor", "load_predictor"]
