"""Image transfer networks f_p (positions) and f_n (normals) of paper §3.2."""

from skinfree.model.config import DecoderConfig, EncoderConfig, ModelConfig, RefineConfig
from skinfree.model.loss import masked_l1, masked_mae_sums
from skinfree.model.network import MODALITIES, TransferNet, fold_views, predict_views, unfold_views
from skinfree.model.predictor import TransferPredictor

__all__ = [
    "MODALITIES",
    "DecoderConfig",
    "EncoderConfig",
    "ModelConfig",
    "RefineConfig",
    "TransferNet",
    "TransferPredictor",
    "fold_views",
    "masked_l1",
    "masked_mae_sums",
    "predict_views",
    "unfold_views",
]
