"""ViVLA policy model: configuration, vocabulary, sequence building, network, decoding."""

from vivla.models.vivla.building import build_policy, load_tokenizer
from vivla.models.vivla.configuration_vivla import ViVLAConfig
from vivla.models.vivla.modeling_vivla import ViVLAForActionPrediction
from vivla.models.vivla.processing_vivla import PolicySample, SequenceBuilder, collate

__all__ = ["PolicySample", "SequenceBuilder", "ViVLAConfig", "ViVLAForActionPrediction",
           "build_policy", "collate", "load_tokenizer"]
