"""ViVLA's latent action tokenizer (A3C): configuration, networks, buffer, objective."""

from vivla.models.latent_action.configuration_latent_action import LatentActionConfig
from vivla.models.latent_action.modeling_latent_action import LatentActionTokenizer

__all__ = ["LatentActionConfig", "LatentActionTokenizer"]
