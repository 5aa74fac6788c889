"""Expert-agent pairing by instruction similarity, without any N x N episode matrix.

ViVLA pairs an expert video with an agent trajectory whose task instructions have a
Sentence-BERT cosine similarity above a threshold (0.9 in the paper). Episodes
share few distinct instructions, so the work is done on instructions:

1. ``similar_instructions``: each distinct instruction is embedded once; a
   chunked T x T product keeps, per instruction, the instructions above the
   threshold (a CSR neighbour list) and accumulates a histogram of all pair
   similarities. Only pairs inside one split group (seen with seen, unseen with
   unseen) are kept, so no unseen task reaches training through a neighbour.
2. ``PairSampler``: expert episodes grouped by instruction; an agent episode's
   pool is the union of its neighbours' groups, and experts are drawn from the
   pool uniformly and lazily (a search in cumulative group sizes), so a task
   with many episodes never expands into all its combinations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HIST_BINS = np.linspace(-1.0, 1.0, 201)


def _histogram(values: np.ndarray) -> np.ndarray:
    """Counts over HIST_BINS (uniform bins: one bincount instead of a search per value)."""
    nbins = len(HIST_BINS) - 1
    idx = ((np.clip(values, -1.0, 1.0) + 1.0) * (nbins / 2.0)).astype(np.int64)
    return np.bincount(np.minimum(idx, nbins - 1), minlength=nbins)


@dataclass(frozen=True)
class SimilarInstructions:
    """CSR neighbour lists: instruction i is similar to ``indices[indptr[i]:indptr[i+1]]``."""

    indptr: np.ndarray       # (T+1,) int64
    indices: np.ndarray      # (E,) int32, sorted within a row
    similarity: np.ndarray   # (E,) float32
    histogram: np.ndarray    # counts over HIST_BINS of the similarities of all pairs i < j

    @property
    def num_instructions(self) -> int:
        return len(self.indptr) - 1

    def row(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.indptr[i], self.indptr[i + 1]
        return self.indices[a:b], self.similarity[a:b]


def similar_instructions(embeddings: np.ndarray, threshold: float,
                         groups: np.ndarray | None = None, chunk: int = 1024) -> SimilarInstructions:
    """Neighbours above ``threshold`` (an instruction is its own neighbour).

    ``embeddings`` are L2-normalised rows (T, D); ``groups`` (T,) ints, and only
    pairs within one group are kept (the seen / unseen split). Memory is
    O(chunk * T) for the products plus the kept pairs.
    """
    emb = np.ascontiguousarray(embeddings, dtype=np.float32)
    t = len(emb)
    groups = np.zeros(t, dtype=np.int64) if groups is None else np.asarray(groups)
    if groups.shape != (t,):
        raise ValueError(f"groups must have shape ({t},), got {groups.shape}")
    counts = np.zeros(t, dtype=np.int64)
    rows_idx, rows_sim = [], []
    hist = np.zeros(len(HIST_BINS) - 1, dtype=np.int64)
    for a in range(0, t, chunk):
        sims = emb[a:a + chunk] @ emb.T                      # (c, T)
        c = len(sims)
        # Histogram over pairs i < j only (each unordered pair once, no self pairs).
        upper = np.arange(t)[None, :] > np.arange(a, a + c)[:, None]
        hist += _histogram(sims[upper])
        keep = (sims > threshold) & (groups[a:a + c, None] == groups[None, :])
        keep[np.arange(c), np.arange(a, a + c)] = True     # self is always a neighbour
        r, j = np.nonzero(keep)                              # row-major: sorted per row
        counts[a:a + c] = np.bincount(r, minlength=c)
        rows_idx.append(j.astype(np.int32))
        rows_sim.append(np.minimum(sims[r, j], 1.0).astype(np.float32))
    indptr = np.zeros(t + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    return SimilarInstructions(indptr, np.concatenate(rows_idx) if rows_idx else np.zeros(0, np.int32),
                               np.concatenate(rows_sim) if rows_sim else np.zeros(0, np.float32),
                               hist)


@dataclass(frozen=True)
class Pairs:
    agent: np.ndarray        # (P,) agent episode rows
    expert: np.ndarray       # (P,) expert episode rows
    similarity: np.ndarray   # (P,) instruction similarity of the pair


class PairSampler:
    """Draws expert episodes for agent episodes from similar instructions, lazily.

    ``instruction`` (N,) is every episode's instruction id, ``is_expert`` (N,)
    which episodes may serve as expert videos, ``scene`` (N,) an id per (task,
    initial state) or -1 when unknown: with ``exclude_same_scene`` an expert
    never shows the agent's own initial scene. An episode is never its own expert.
    """

    def __init__(self, similar: SimilarInstructions, instruction: np.ndarray,
                 is_expert: np.ndarray, scene: np.ndarray | None = None,
                 exclude_same_scene: bool = True):
        self.similar = similar
        self.instruction = np.asarray(instruction, dtype=np.int64)
        n = len(self.instruction)
        self.scene = np.full(n, -1, np.int64) if scene is None else np.asarray(scene, np.int64)
        self.exclude_same_scene = exclude_same_scene
        experts = np.flatnonzero(np.asarray(is_expert, dtype=bool))
        order = np.argsort(self.instruction[experts], kind="stable")
        self.expert_rows = experts[order]                       # grouped by instruction
        per_instr = np.bincount(self.instruction[experts], minlength=similar.num_instructions)
        self.group_start = np.concatenate([[0], np.cumsum(per_instr)])
        # Cumulative pool sizes over the CSR entries: entry e holds per_instr[indices[e]].
        self._cum = np.cumsum(per_instr[similar.indices], dtype=np.int64)
        before = np.concatenate([[0], self._cum])
        self._row_base = before[similar.indptr[:-1]]
        self.pool_size = before[similar.indptr[1:]] - self._row_base   # (T,) experts per instr

    def _draw(self, agents: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        instr = self.instruction[agents]
        u = (rng.random(len(agents)) * self.pool_size[instr]).astype(np.int64)
        g = self._row_base[instr] + u
        e = np.searchsorted(self._cum, g, side="right")           # CSR entry of the draw
        offset = g - np.where(e > 0, self._cum[np.maximum(e - 1, 0)], 0)
        j = self.similar.indices[e]
        return self.expert_rows[self.group_start[j] + offset], self.similar.similarity[e]

    def _valid(self, agents: np.ndarray, experts: np.ndarray) -> np.ndarray:
        ok = agents != experts
        if self.exclude_same_scene:
            sa, se = self.scene[agents], self.scene[experts]
            ok &= ~((sa >= 0) & (sa == se))
        return ok

    def sample(self, agents: np.ndarray, k: int, rng: np.random.Generator,
               rounds: int = 4) -> Pairs:
        """Up to ``k`` distinct valid experts per agent episode (fewer if the pool is small).

        Each round draws the missing experts of every agent; invalid draws and
        repeats are dropped by one sort of the pair keys, and the next round
        tops up the agents that are still short.
        """
        agents = np.unique(np.asarray(agents, dtype=np.int64))
        agents = agents[self.pool_size[self.instruction[agents]] > 0]
        n = np.int64(len(self.instruction))
        keys = np.zeros(0, dtype=np.int64)
        sims = np.zeros(0, dtype=np.float32)
        need = np.full(len(agents), k, dtype=np.int64)
        for _ in range(rounds):
            wanted = np.repeat(agents, need)
            if not len(wanted):
                break
            experts, s = self._draw(wanted, rng)
            ok = self._valid(wanted, experts)
            keys = np.concatenate([keys, wanted[ok] * n + experts[ok]])
            sims = np.concatenate([sims, s[ok]])
            order = np.argsort(keys, kind="stable")
            keys, sims = keys[order], sims[order]
            first = np.ones(len(keys), dtype=bool)
            first[1:] = keys[1:] != keys[:-1]
            keys, sims = keys[first], sims[first]
            have = np.bincount(np.searchsorted(agents, keys // n), minlength=len(agents))
            need = np.maximum(k - have, 0)
        # Keep at most k per agent (a round may have overshot nobody: draws = shortfall).
        return Pairs(keys // n, keys % n, sims)
