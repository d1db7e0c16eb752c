"""Networks and their registry. Importing this package registers every model."""

from core.models import autoencoder, ensemble, patchclass, railmask  # noqa: F401  (registers the factories)
from core.models.preprocess import preprocess
from core.models.registry import create_model, list_models, model_config, register_model

__all__ = ["create_model", "list_models", "model_config", "preprocess", "register_model"]
