"""Stages of the latent action tokenizer: ``lat_train``, ``lat_eval``, ``lat_label``."""
