"""Models in transformers style: a ``PretrainedConfig`` and a ``PreTrainedModel`` per folder."""
