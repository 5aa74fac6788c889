"""Stage ``pairs``: pair expert videos with agent trajectories of similar tasks.

Reads the episode stores of ``pairs.stores``, applies the seen / unseen split,
embeds each distinct instruction once with Sentence-BERT and samples expert
episodes for every agent episode among instructions with cosine similarity
above ``pairs.threshold`` (``vivla.data.pairing``). Writes, atomically, into
``pairs.output``:

- ``episodes.parquet``: one row per episode of every store, with its split;
  training stages read their episodes from here (``split == "seen"``).
- ``instructions.parquet``: distinct instructions, split, episode count, embedding.
- ``task_pairs.parquet``: similar instruction pairs (the CSR lists, flattened).
- ``pairs.parquet``: expert episode, agent episode, similarity, embodiments, suite, split.
- ``split.json``: the split that was applied (which tasks are unseen, with instructions).

Seen pairs feed training; unseen pairs (both sides unseen tasks) only evaluation.
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from vivla.atomic import atomic_directory, write_bytes_atomic, write_text_atomic
from vivla.config import PairsParams, Params
from vivla.data.pairing import HIST_BINS, PairSampler, SimilarInstructions, similar_instructions
from vivla.data.split import SEEN, UNSEEN, TaskSplit, normalize_instruction
from vivla.data.store import EpisodeStore

PAIRS_FILE = "pairs.parquet"
EPISODES_FILE = "episodes.parquet"
INSTRUCTIONS_FILE = "instructions.parquet"
TASK_PAIRS_FILE = "task_pairs.parquet"
SPLIT_FILE = "split.json"


def episode_table(stores: dict[str, EpisodeStore], split: TaskSplit) -> pd.DataFrame:
    """One row per episode of every store, with its instruction and split."""
    rows = []
    for name, store in stores.items():
        for ep in store.episodes:
            suite = ep["vivla/suite"] or None
            task_index = int(ep["vivla/suite_task_index"])
            instruction = ep["tasks"][0]
            rows.append({
                "store": name, "episode_index": int(ep["episode_index"]),
                "instruction": instruction,
                "embodiment": ep["vivla/embodiment"], "role": ep["vivla/role"],
                "suite": suite or "", "suite_task_index": task_index,
                "init_state_index": int(ep["vivla/init_state_index"]),
                "length": int(ep["length"]),
                "perturbed_steps": int(ep["vivla/perturbed_steps"]),
                "split": split.of(suite, task_index if task_index >= 0 else None, instruction),
            })
    return pd.DataFrame(rows)


def distinct_instructions(episodes: pd.DataFrame) -> tuple[pd.DataFrame, np.ndarray]:
    """Distinct instructions (compared normalised) and each episode's instruction id."""
    # Normalise each distinct raw string once, not once per episode.
    raw_ids, raw = pd.factorize(episodes["instruction"])
    norm_ids, uniques = pd.factorize(pd.Series(raw).map(normalize_instruction))
    ids = norm_ids.astype(np.int64)[raw_ids]
    by_id = episodes.assign(instruction_id=ids).groupby("instruction_id", sort=True)
    table = pd.DataFrame({
        "instruction_id": np.arange(len(uniques)),
        "instruction": by_id["instruction"].first().to_numpy(),
        # An instruction is unseen if any of its episodes is (the split rule makes them agree).
        "split": by_id["split"].agg(lambda s: UNSEEN if (s == UNSEEN).any() else SEEN).to_numpy(),
        "episodes": by_id.size().to_numpy(),
    })
    return table, ids


def _write_parquet(path: Path, df: pd.DataFrame) -> None:
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False), path)


def similarity_histogram(hist: np.ndarray, threshold: float, out: str | Path,
                         title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5), dpi=100)
    centers = (HIST_BINS[:-1] + HIST_BINS[1:]) / 2
    ax.bar(centers, hist, width=HIST_BINS[1] - HIST_BINS[0], color="#4c72b0")
    ax.axvline(threshold, color="#c44e52", linestyle="--", label=f"threshold {threshold:g}")
    ax.set_yscale("log" if hist.max() > 100 else "linear")
    ax.set_xlabel("cosine similarity of two distinct instructions")
    ax.set_ylabel("instruction pairs")
    ax.set_title(title, fontsize=9)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return write_bytes_atomic(out, buf.getvalue())


def cross_task_report(task_pairs: pd.DataFrame, pairs: pd.DataFrame,
                      instructions: pd.DataFrame, threshold: float) -> str:
    """Markdown list of the instruction pairs that paired two different tasks."""
    cross = task_pairs[task_pairs.agent_instruction_id != task_pairs.expert_instruction_id]
    counts = (pairs[pairs.agent_instruction_id != pairs.expert_instruction_id]
              .groupby(["agent_instruction_id", "expert_instruction_id"]).size())
    text = instructions.set_index("instruction_id")["instruction"]
    lines = [f"# Expert-agent pairs across tasks (similarity > {threshold:g})", "",
             f"{len(cross)} ordered instruction pairs of different tasks are above the threshold; "
             f"{int(counts.sum()) if len(counts) else 0} of the sampled episode pairs use one.", ""]
    if len(cross):
        lines += ["| similarity | split | agent instruction | expert instruction | episode pairs |",
                  "|---:|---|---|---|---:|"]
        for r in cross.sort_values("similarity", ascending=False).itertuples():
            n = int(counts.get((r.agent_instruction_id, r.expert_instruction_id), 0))
            lines.append(f"| {r.similarity:.3f} | {r.split} | {text[r.agent_instruction_id]} | "
                         f"{text[r.expert_instruction_id]} | {n} |")
    return "\n".join(lines) + "\n"


def build_pairs(episodes: pd.DataFrame, instructions: pd.DataFrame, emb: np.ndarray,
                p: PairsParams) -> tuple[pd.DataFrame, pd.DataFrame, np.ndarray, SimilarInstructions]:
    """Sample the pairs of an episode table (columns of ``episode_table`` + instruction_id)."""
    groups = (instructions["split"] == UNSEEN).to_numpy().astype(np.int64)
    similar = similar_instructions(emb, p.threshold, groups)
    init = episodes.init_state_index.to_numpy()
    # A scene is one task's initial state; -1 (unknown init state) never excludes a pair.
    scene = np.where(init >= 0, pd.factorize(episodes.instruction_id * (init.max() + 1) + init)[0],
                     -1)
    # A perturbed episode's video shows pushes, not the task done well: never an expert video.
    is_expert = (episodes.perturbed_steps == 0).to_numpy()
    if p.expert_embodiments is not None:
        is_expert &= episodes.embodiment.isin(p.expert_embodiments).to_numpy()
    sampler = PairSampler(similar, episodes.instruction_id.to_numpy(), is_expert, scene,
                          exclude_same_scene=p.exclude_same_init)
    agents = np.flatnonzero(episodes.role.isin(p.agent_roles).to_numpy())
    drawn = sampler.sample(agents, p.experts_per_agent_episode, np.random.default_rng(p.seed))

    def take(column: str, rows: np.ndarray):
        # Strings go through category codes: a take of millions of rows stays a numpy take.
        values = episodes[column]
        if values.dtype.kind in "iuf":
            return values.to_numpy()[rows]
        cat = values.astype("category")
        return pd.Categorical.from_codes(cat.cat.codes.to_numpy()[rows], cat.cat.categories)

    a, e = drawn.agent, drawn.expert
    pairs = pd.DataFrame({
        "expert_store": take("store", e), "expert_episode": take("episode_index", e),
        "agent_store": take("store", a), "agent_episode": take("episode_index", a),
        "expert_row": e, "agent_row": a, "similarity": drawn.similarity,
        "expert_embodiment": take("embodiment", e), "agent_embodiment": take("embodiment", a),
        "suite": take("suite", a), "split": take("split", a),
        "expert_instruction_id": take("instruction_id", e),
        "agent_instruction_id": take("instruction_id", a),
    })
    src = np.repeat(np.arange(similar.num_instructions), np.diff(similar.indptr))
    task_pairs = pd.DataFrame({"agent_instruction_id": src,
                               "expert_instruction_id": similar.indices.astype(np.int64),
                               "similarity": similar.similarity,
                               "split": instructions["split"].to_numpy()[src]})
    return pairs, task_pairs, agents, similar


def write_pairs(out: Path, episodes: pd.DataFrame, instructions: pd.DataFrame,
                task_pairs: pd.DataFrame, pairs: pd.DataFrame, split_record: dict) -> Path:
    with atomic_directory(out) as tmp:
        _write_parquet(tmp / EPISODES_FILE, episodes)
        _write_parquet(tmp / INSTRUCTIONS_FILE, instructions)
        _write_parquet(tmp / TASK_PAIRS_FILE, task_pairs)
        _write_parquet(tmp / PAIRS_FILE, pairs)
        (tmp / SPLIT_FILE).write_text(json.dumps(split_record, indent=2) + "\n")
    return out


def run_pairs(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    """The ``pairs`` stage: returns its metrics (written by the caller)."""
    from vivla.data.embedding import InstructionEmbedder

    p = params.pairs
    stores = {name: EpisodeStore(root / name) for name in p.stores}
    split = TaskSplit(params.split)
    episodes = episode_table(stores, split)
    instructions, episodes["instruction_id"] = distinct_instructions(episodes)

    t0 = time.perf_counter()
    embedder = InstructionEmbedder(p.model)
    emb = embedder.embed(instructions["instruction"].tolist(), batch_size=p.batch_size)
    embed_seconds = time.perf_counter() - t0

    t1 = time.perf_counter()
    pairs, task_pairs, agents, similar = build_pairs(episodes, instructions, emb, p)
    pair_seconds = time.perf_counter() - t1
    instructions["embedding"] = list(emb)

    write_pairs(root / p.output, episodes, instructions, task_pairs, pairs, split.record())

    hist_png = similarity_histogram(
        similar.histogram, p.threshold, root / p.histogram,
        f"{len(instructions)} instructions, {len(episodes)} episodes ({p.model})")
    report = write_text_atomic(root / p.report,
                               cross_task_report(task_pairs, pairs, instructions, p.threshold))
    if tracker is not None:
        tracker.log_artifact(hist_png)
        tracker.log_artifact(report)
    return pairs_metrics(episodes, instructions, pairs, task_pairs, agents, embed_seconds,
                         pair_seconds)


def pairs_metrics(episodes: pd.DataFrame, instructions: pd.DataFrame, pairs: pd.DataFrame,
                  task_pairs: pd.DataFrame, agents: np.ndarray, embed_seconds: float,
                  pair_seconds: float) -> dict[str, Any]:
    def counts(series: pd.Series) -> dict[str, int]:
        return {str(k): int(v) for k, v in series.astype(str).value_counts().sort_index().items()}

    cross = pairs.agent_instruction_id != pairs.expert_instruction_id
    paired_agents = pairs.agent_row.nunique()
    return {
        "episodes": len(episodes),
        "episodes_by_split": counts(episodes.split),
        "instructions": len(instructions),
        "instructions_by_split": counts(instructions.split),
        "unseen_instructions": sorted(instructions.instruction[instructions.split == UNSEEN]),
        "task_pairs_above_threshold": int((task_pairs.agent_instruction_id
                                           != task_pairs.expert_instruction_id).sum()),
        "pairs": len(pairs),
        "pairs_by_split": counts(pairs.split),
        "pairs_by_embodiment": counts(pairs.expert_embodiment.astype(str) + "_to_"
                                      + pairs.agent_embodiment.astype(str)),
        "pairs_across_tasks": int(cross.sum()),
        "agent_episodes": len(agents),
        "agent_episodes_without_expert": int(len(agents) - paired_agents),
        "mean_similarity": float(pairs.similarity.mean()) if len(pairs) else 0.0,
        "embed_seconds": embed_seconds,
        "pair_seconds": pair_seconds,
    }
