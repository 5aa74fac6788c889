"""Stage ``lat_eval``: compare the tokenizer variants on held-out episodes.

Held-out = episodes of unseen tasks (no tokenizer ever trained on them). For
each variant:

- ``psnr`` of the reconstruction of I_{t+H} (and ``psnr_copy``: predicting I_t,
  the floor any decoder must beat);
- ``perplexity`` and ``usage`` of the codes on the held-out pairs;
- ``cycle_accuracy``: codes of held-out pairs, shuffled, decoded onto other
  held-out frames and re-encoded; share of code tokens recovered;
- ``cross_embodiment_agreement``: for a Panda and a UR5e episode of the same task
  from the same initial state, code tokens that agree at aligned times. The two
  episodes are aligned by dynamic time warping on the end-effector position
  (both robots follow the same privileged waypoints, at their own pace);
  ``agreement_chance`` is the same count with the UR5e times shuffled;
- ``transfer_consistency``: the code of a Panda frame pair applied to a UR5e
  frame (and the reverse), re-encoded from (frame, generated frame): share of
  tokens that come back;
- ``aligned_psnr_transfer``: the paper's Fig. 3a with a ground truth. A Panda
  code at a task stage decoded onto the UR5e frame at the same stage (DTW) and
  compared with the UR5e's real next frame (and the reverse); bracketed by
  ``aligned_psnr_own_code`` (the robot's own codes) and
  ``aligned_psnr_shuffled_code`` (the other robot's codes at random stages);
- ``agreement_above_chance`` and ``code_use_psnr_gain`` (own-code minus
  shuffled-code PSNR): a collapsed codebook agrees "perfectly" and transfers
  "consistently", but gains nothing on either of these.

Pictures in ``lat.report_dir``: reconstruction grid, transfer grid, and a 2-D
PCA of the latent actions coloured by embodiment (the paper's Fig. 3b).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from vivla.atomic import write_bytes_atomic
from vivla.config import Params
from vivla.data import schema
from vivla.data.store import EpisodeStore
from vivla.latent.data import FramePairs, episode_table, split_tables, to_model_frames
from vivla.models.latent_action import LatentActionTokenizer
from vivla.models.latent_action.objective import psnr


def dtw_path(a: np.ndarray, b: np.ndarray) -> list[tuple[int, int]]:
    """Dynamic-time-warping alignment of two sequences of vectors (Euclidean cost)."""
    n, m = len(a), len(b)
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            acc[i, j] = cost[i - 1, j - 1] + min(acc[i - 1, j], acc[i, j - 1], acc[i - 1, j - 1])
    i, j, path = n, m, []
    while i > 0 and j > 0:
        path.append((i - 1, j - 1))
        step = np.argmin([acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]])
        i, j = (i - 1, j - 1) if step == 0 else (i - 1, j) if step == 1 else (i, j - 1)
    return path[::-1]


class EpisodeCodes:
    """Codes and pre-quantization latents of every (t, t+H) anchor of one episode."""

    def __init__(self, model: LatentActionTokenizer, store: EpisodeStore, episode: int,
                 image_key: str, horizon: int, stride: int, image_size: int):
        length = store.episodes[episode]["length"]
        anchors = np.arange(0, length - horizon, stride)
        frames = to_model_frames(torch.from_numpy(store.read_frames(episode, image_key)),
                                 image_size)
        with torch.no_grad():
            z_e = model.encoder(frames[anchors], frames[anchors + horizon])
        self.anchors = anchors
        self.z_e = z_e
        self.codes = model.quantizer.distances(z_e).argmin(-1).numpy()
        self.eef = store.read_vectors(episode, schema.STATE_KEY)[anchors, :3]
        self.frames = frames


def aligned_anchors(a: EpisodeCodes, b: EpisodeCodes) -> tuple[np.ndarray, np.ndarray]:
    """Anchor indices of a and b at the same stage of the task (DTW on eef positions)."""
    path = dtw_path(a.eef, b.eef)
    ia, ib = (np.array(p) for p in zip(*path, strict=True))
    return ia, ib


def cross_embodiment_agreement(a: EpisodeCodes, b: EpisodeCodes,
                               rng: np.random.Generator) -> tuple[float, float]:
    ia, ib = aligned_anchors(a, b)
    agree = float((a.codes[ia] == b.codes[ib]).mean())
    chance = float((a.codes[ia] == b.codes[rng.permutation(ib)]).mean())
    return agree, chance


@torch.no_grad()
def aligned_transfer_psnr(model: LatentActionTokenizer, src: EpisodeCodes, dst: EpisodeCodes,
                          horizon: int, rng: np.random.Generator) -> dict[str, float]:
    """Decode src's codes onto dst's frames at aligned times; compare with dst's real future.

    The real I_{t+H} of the other robot at the same task stage is the ground truth
    of a transferred motion: ``transfer`` should approach ``own_code`` (dst's own
    codes, an upper bound) and beat ``shuffled_code`` (src codes at random times).
    """
    i_src, i_dst = aligned_anchors(src, dst)
    t = torch.as_tensor(dst.anchors[i_dst])
    frame, future = dst.frames[t], dst.frames[t + horizon]
    src_codes = torch.as_tensor(src.codes[i_src])
    own = torch.as_tensor(dst.codes[i_dst])
    shuffled = src_codes[torch.as_tensor(rng.permutation(len(src_codes)))]
    return {name: psnr(model.decode_codes(frame, codes), future).item()
            for name, codes in (("transfer", src_codes), ("own_code", own),
                                ("shuffled_code", shuffled))}


@torch.no_grad()
def evaluate_variant(model: LatentActionTokenizer, data: FramePairs, held_out: pd.DataFrame,
                     root: Path, params: Params, rng_seed: int = 0) -> tuple[dict, dict]:
    lat = params.lat
    model.eval()
    rng = np.random.default_rng(rng_seed)
    idx = rng.choice(len(data), size=min(lat.eval_pairs, len(data)), replace=False)
    batch = data.batch(np.sort(idx))
    x, y, emb = batch["frame_t"], batch["frame_th"], batch["embodiment"]
    out = model(x, y)
    k = model.config.codebook_size
    counts = np.bincount(out.indices.flatten().numpy(), minlength=k)
    share = counts / counts.sum()
    nz = share[share > 0]
    metrics: dict[str, Any] = {
        "eval_pairs": len(idx),
        "psnr": psnr(out.reconstruction, y).item(),
        "psnr_copy": psnr(x, y).item(),
        "perplexity": float(np.exp(-(nz * np.log(nz)).sum())),
        "usage": float((counts > 0).mean()),
    }
    g = torch.Generator().manual_seed(rng_seed)
    perm = torch.randperm(len(x), generator=g)
    targets = out.indices[perm]
    recovered = model.tokenize(x, model.decode_codes(x, targets))
    metrics["cycle_accuracy"] = (recovered == targets).float().mean().item()

    # Transfer across embodiments: Panda codes onto UR5e frames and the reverse.
    names = data.embodiments
    hits, total = 0.0, 0
    if len(names) > 1:
        for src in range(len(names)):
            s_idx = torch.nonzero(emb == src).flatten()
            d_idx = torch.nonzero(emb != src).flatten()
            if not len(s_idx) or not len(d_idx):
                continue
            n = min(len(s_idx), len(d_idx))
            codes = out.indices[s_idx[:n]]
            frames_c = x[d_idx[torch.randperm(len(d_idx), generator=g)[:n]]]
            back = model.tokenize(frames_c, model.decode_codes(frames_c, codes))
            hits += (back == codes).float().sum().item()
            total += codes.numel()
    metrics["transfer_consistency"] = hits / total if total else None

    # Cross-embodiment agreement on (task, init state) with both robots held out.
    stores: dict[str, EpisodeStore] = {}
    agree, chance, transfer = [], [], []
    crng = np.random.default_rng(rng_seed)
    for _, rows in held_out[held_out.init_state_index >= 0].groupby(
            ["instruction_id", "init_state_index"]):
        panda, ur5e = rows[rows.embodiment == "Panda"], rows[rows.embodiment == "UR5e"]
        if panda.empty or ur5e.empty:
            continue
        p, u = panda.iloc[0], ur5e.iloc[0]
        codes = []
        for r in (p, u):
            store = stores.setdefault(r.store, EpisodeStore(root / r.store))
            codes.append(EpisodeCodes(model, store, int(r.episode_index), lat.image_key,
                                      lat.horizon, lat.stride, model.config.image_size))
        a, c = cross_embodiment_agreement(codes[0], codes[1], crng)
        agree.append(a)
        chance.append(c)
        for src, dst in ((codes[0], codes[1]), (codes[1], codes[0])):
            transfer.append(aligned_transfer_psnr(model, src, dst, lat.horizon, crng))
    metrics["cross_embodiment_pairs"] = len(agree)
    metrics["cross_embodiment_agreement"] = float(np.mean(agree)) if agree else None
    metrics["agreement_chance"] = float(np.mean(chance)) if chance else None
    for key in ("transfer", "own_code", "shuffled_code"):
        metrics[f"aligned_psnr_{key}"] = (float(np.mean([t[key] for t in transfer]))
                                          if transfer else None)
    # The readings that cannot be won by a collapsed codebook: agreement beyond what
    # shuffled times give, and how much the decoder gains from the right code at all.
    metrics["agreement_above_chance"] = _diff(metrics["cross_embodiment_agreement"],
                                              metrics["agreement_chance"])
    metrics["code_use_psnr_gain"] = _diff(metrics["aligned_psnr_own_code"],
                                          metrics["aligned_psnr_shuffled_code"])
    pictures = {"x": x[:6], "y": y[:6], "recon": out.reconstruction[:6].clamp(0, 1),
                "z_e": out.z_e.flatten(1).numpy(), "embodiment": emb.numpy(), "names": names}
    return metrics, pictures


def _to_uint8(t: torch.Tensor) -> np.ndarray:
    return (t.clamp(0, 1).permute(0, 2, 3, 1).numpy() * 255).round().astype(np.uint8)


def _save_figure(fig, out: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return write_bytes_atomic(out, buf.getvalue())


def reconstruction_grid(pics: dict[str, dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(pics)
    first = pics[names[0]]
    cols = ["I_t", "I_t+H", *[f"{n}: decoded" for n in names]]
    rows = len(first["x"])
    fig, axes = plt.subplots(rows, len(cols), figsize=(1.6 * len(cols), 1.6 * rows),
                             squeeze=False)
    images = [_to_uint8(first["x"]), _to_uint8(first["y"])] + [_to_uint8(pics[n]["recon"])
                                                               for n in names]
    for r in range(rows):
        for c, imgs in enumerate(images):
            axes[r, c].imshow(imgs[r])
            axes[r, c].axis("off")
            if r == 0:
                axes[r, c].set_title(cols[c], fontsize=7)
    fig.tight_layout()
    return _save_figure(fig, out)


@torch.no_grad()
def transfer_grid(models: dict[str, LatentActionTokenizer], data: FramePairs, out: Path,
                  rows: int = 4, seed: int = 0) -> Path:
    """Reference motion (another embodiment) applied to a target frame, per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    batch = data.batch(rng.choice(len(data), size=min(64, len(data)), replace=False))
    emb = batch["embodiment"].numpy()
    src = np.flatnonzero(emb == 0)[:rows]
    dst = np.flatnonzero(emb != 0)[:rows] if (emb != 0).any() else np.flatnonzero(emb == 0)[::-1][:rows]
    n = min(len(src), len(dst))
    cols = ["ref I_t", "ref I_t+H", "target", *[f"{k}: applied" for k in models]]
    fig, axes = plt.subplots(max(n, 1), len(cols), figsize=(1.6 * len(cols), 1.6 * max(n, 1)),
                             squeeze=False)
    for r in range(n):
        x, y = batch["frame_t"][src[r:r + 1]], batch["frame_th"][src[r:r + 1]]
        tgt = batch["frame_t"][dst[r:r + 1]]
        images = [x, y, tgt] + [m.decode_codes(tgt, m.tokenize(x, y)) for m in models.values()]
        for c, img in enumerate(images):
            axes[r, c].imshow(_to_uint8(img)[0])
            axes[r, c].axis("off")
            if r == 0:
                axes[r, c].set_title(cols[c], fontsize=7)
    fig.tight_layout()
    return _save_figure(fig, out)


def latent_projection(pics: dict[str, dict], out: Path) -> Path:
    """2-D PCA of pre-quantization latent actions, one panel per variant, by embodiment."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(pics), figsize=(4 * len(pics), 3.6), squeeze=False)
    for ax, (name, p) in zip(axes[0], pics.items(), strict=True):
        z = p["z_e"] - p["z_e"].mean(0)
        _, _, vt = np.linalg.svd(z, full_matrices=False)
        xy = z @ vt[:2].T
        for e, label in enumerate(p["names"]):
            sel = p["embodiment"] == e
            ax.scatter(xy[sel, 0], xy[sel, 1], s=8, alpha=0.7, label=label)
        ax.set_title(f"{name}: latent actions (PCA)", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _save_figure(fig, out)


def run_lat_eval(params: Params, root: Path, tracker=None) -> dict[str, Any]:
    lat = params.lat
    table = episode_table(root, lat.pairs)
    _, held_out = split_tables(table)
    if held_out.empty:
        raise ValueError(f"{root / lat.pairs}: no unseen-task episodes to evaluate on")
    data = FramePairs.from_table(root, held_out, lat.image_key, lat.horizon, lat.stride,
                                 lat.model.image_size,
                                 embodiments=sorted(table.embodiment.unique()))
    models = {name: LatentActionTokenizer.from_pretrained(root / lat.output / name)
              for name in lat.variants}
    results: dict[str, Any] = {"held_out_episodes": len(held_out), "held_out_pairs": len(data),
                               "variants": {}}
    pics = {}
    for name, model in models.items():
        results["variants"][name], pics[name] = evaluate_variant(model, data, held_out, root,
                                                                 params, lat.seed)
    report = root / lat.report_dir
    files = [reconstruction_grid(pics, report / "reconstructions.png"),
             transfer_grid(models, data, report / "transfer.png", seed=lat.seed),
             latent_projection(pics, report / "latent_space.png")]
    names = list(models)
    if len(names) > 1:
        base = names[1]
        results["comparison"] = {
            f"{names[0]}_vs_{base}": {
                key: _diff(results["variants"][names[0]].get(key),
                           results["variants"][base].get(key))
                for key in ("agreement_above_chance", "cross_embodiment_agreement",
                            "transfer_consistency", "aligned_psnr_transfer",
                            "code_use_psnr_gain", "cycle_accuracy", "psnr", "perplexity")}}
    if tracker is not None:
        for f in files:
            tracker.log_artifact(f)
    return results


def _diff(a, b):
    return None if a is None or b is None else a - b
