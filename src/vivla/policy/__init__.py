"""ViVLA: the one-shot video-conditioned policy (issue 5) and the interface evaluation drives."""
