"""Segmentation networks and the registry that names them."""

from luseg.models.registry import build_model, list_models, model_info, register_model

__all__ = ["build_model", "list_models", "model_info", "register_model"]
