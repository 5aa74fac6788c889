"""Latent action buffer: the code indices of the previous B batches (A3C's Z)."""

from __future__ import annotations

from collections import deque

import torch


class LatentActionBuffer:
    """FIFO of the last ``batches`` batches of code indices, with their embodiment ids.

    The cycle-consistency loss samples latent actions from here and applies them
    to frames of the current batch (possibly of another embodiment). With
    ``batches == 0`` nothing is kept and callers use the current batch instead.
    """

    def __init__(self, batches: int):
        if batches < 0:
            raise ValueError(f"batches must be >= 0, got {batches}")
        self.batches = batches
        self._items: deque[tuple[torch.Tensor, torch.Tensor]] = deque(maxlen=batches or None)

    def __len__(self) -> int:
        return len(self._items)

    @property
    def size(self) -> int:
        """Number of latent actions held."""
        return sum(len(i) for i, _ in self._items)

    def push(self, indices: torch.Tensor, embodiment: torch.Tensor) -> None:
        if self.batches == 0:
            return
        if indices.ndim != 2 or embodiment.shape != indices.shape[:1]:
            raise ValueError(f"indices must be (B, l_z) and embodiment (B,), got "
                             f"{tuple(indices.shape)} and {tuple(embodiment.shape)}")
        self._items.append((indices.detach().cpu().long(), embodiment.detach().cpu().long()))

    def sample(self, n: int, generator: torch.Generator | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` latent actions drawn uniformly with replacement: (n, l_z), (n,)."""
        if not self._items:
            raise ValueError("the latent action buffer is empty")
        indices = torch.cat([i for i, _ in self._items])
        embodiment = torch.cat([e for _, e in self._items])
        pick = torch.randint(len(indices), (n,), generator=generator)
        return indices[pick], embodiment[pick]

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Tensors only (saved with safetensors when training resumes)."""
        out = {}
        for k, (i, e) in enumerate(self._items):
            out[f"buffer.{k}.indices"] = i
            out[f"buffer.{k}.embodiment"] = e
        return out

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self._items.clear()
        k = 0
        while f"buffer.{k}.indices" in state:
            self.push(state[f"buffer.{k}.indices"], state[f"buffer.{k}.embodiment"])
            k += 1
