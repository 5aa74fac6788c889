"""ViVLA: the one-shot video-conditioned policy and the interface evaluation drives."""

from __future__ import annotations


def load_policy(folder, **kwargs):
    """A trained ViVLA folder (``pretrain`` output or ``posttrain`` output) as a BatchPolicy."""
    from vivla.policy.inference import load_policy as _load

    return _load(folder, **kwargs)


__all__ = ["load_policy"]
