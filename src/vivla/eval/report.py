"""The evaluation's outputs: summary metrics, the paper's table, a bar plot, rollout videos."""

from __future__ import annotations

import io
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from vivla.atomic import atomic_file, write_bytes_atomic
from vivla.eval.records import TrialRecord

SUITE_TITLES = {"libero_spatial": "Spatial", "libero_object": "Object", "libero_goal": "Goal",
                "libero_10": "Long"}
SPLITS = ("seen", "unseen")


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float] | None:
    """95% Wilson score interval of a success rate (sound at 0/n and n/n, unlike p +- 2 se)."""
    if trials == 0:
        return None
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def progress_of(recs: list[TrialRecord]) -> dict[str, Any]:
    """The graded measure (``vivla.sim.progress``) over trials that recorded it."""
    graded = [p for r in recs if (p := getattr(r, "progress", None)) and p.get("lifted") is not None]
    if not graded:
        return {}
    out = {"lifted_rate": sum(p["lifted"] for p in graded) / len(graded),
           "mean_closest_approach_m": float(np.mean([p["closest_approach_m"] for p in graded])),
           "mean_max_lift_m": float(np.mean([p["max_lift_m"] for p in graded])),
           "graded_trials": len(graded)}
    # How far beside the goal object the hand first closed (records before this field: none).
    closes = [np.hypot(*o[:2]) for p in graded if (o := p.get("first_close_offset_m"))]
    if closes:
        out["median_first_close_xy_m"] = float(np.median(closes))
        out["closed_trials"] = len(closes)
    return out


def rate_of(recs: list[TrialRecord]) -> dict[str, Any]:
    ran = [r for r in recs if r.ran]
    ok = sum(r.success for r in ran)
    ci = wilson_interval(ok, len(ran))
    return {"success_rate": ok / len(ran) if ran else None, "successes": ok, "trials": len(ran),
            "wilson95": None if ci is None else [round(ci[0], 4), round(ci[1], 4)],
            "errors": sum(r.status == "error" for r in ran),
            "skipped": sum(not r.ran for r in recs), **progress_of(ran)}


def run_label(condition: str, embodiment: str) -> str:
    return f"{condition}/{embodiment}"


def summarize(records: Iterable[TrialRecord]) -> dict[str, Any]:
    """Success per suite x split x condition x expert embodiment, per task, and the failures."""
    recs = sorted(records, key=lambda r: (r.suite, r.task_index, r.condition,
                                          r.expert_embodiment, r.trial))
    groups: dict[tuple, list[TrialRecord]] = {}
    tasks: dict[tuple, list[TrialRecord]] = {}
    for r in recs:
        groups.setdefault((r.suite, r.split, r.condition, r.expert_embodiment), []).append(r)
        tasks.setdefault((r.suite, r.task_index, r.condition, r.expert_embodiment), []).append(r)
    results: dict[str, Any] = {}
    for (suite, split, cond, emb), g in groups.items():
        results.setdefault(suite, {}).setdefault(split, {}).setdefault(cond, {})[emb] = rate_of(g)
    per_task: dict[str, Any] = {}
    for (suite, task, cond, emb), g in tasks.items():
        entry = per_task.setdefault(f"{suite}/{task}", {"split": g[0].split,
                                                        "instruction": "", "runs": {}})
        entry["instruction"] = entry["instruction"] or next((r.instruction for r in g
                                                             if r.instruction), "")
        entry["runs"][run_label(cond, emb)] = rate_of(g)
    by_run: dict[str, Any] = {}
    for r in recs:
        by_run.setdefault(run_label(r.condition, r.expert_embodiment), {}).setdefault(
            r.split, []).append(r)
    averages = {run: {split: rate_of(v) for split, v in sorted(s.items())}
                for run, s in sorted(by_run.items())}
    ran = [r for r in recs if r.ran]
    return {
        "results": results,
        "averages": averages,
        "tasks": per_task,
        "success_rate": (sum(r.success for r in ran) / len(ran)) if ran else None,
        "trials": len(recs),
        "trials_run": len(ran),
        "successes": sum(r.success for r in ran),
        "errors": sum(r.status == "error" for r in ran),
        "skipped": len(recs) - len(ran),
        "failures": [{"key": r.key, "status": r.status, "steps": r.steps, "reason": r.reason}
                     for r in recs if not r.success],
    }


def cell(rate: dict[str, Any] | None) -> str:
    if not rate or not rate["trials"]:
        return "–"
    text = f"{rate['success_rate']:.2f} ({rate['successes']}/{rate['trials']})"
    if rate.get("wilson95"):
        text += " [{:.2f}, {:.2f}]".format(*rate["wilson95"])
    if rate.get("lifted_rate") is not None:
        text += f", lifted {rate['lifted_rate']:.2f}"
    return text


def markdown_table(summary: dict[str, Any], suites: list[str], policy: str,
                   notes: list[str] = ()) -> str:
    """The paper's layout: one row per condition and expert embodiment, Seen / Unseen per suite."""
    runs = list(summary["averages"])
    head = ["Policy", "Condition", "Expert"]
    for s in suites:
        head += [f"{SUITE_TITLES[s]} Seen", f"{SUITE_TITLES[s]} Unseen"]
    head += ["Avg Seen", "Avg Unseen"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 3 + "---:|" * (len(head) - 3)]
    for run in runs:
        cond, emb = run.split("/")
        row = [policy, cond, emb]
        for s in suites:
            for split in SPLITS:
                row.append(cell(summary["results"].get(s, {}).get(split, {}).get(cond, {})
                                 .get(emb)))
        row += [cell(summary["averages"][run].get(split)) for split in SPLITS]
        lines.append("| " + " | ".join(row) + " |")
    from vivla.sim.progress import LIFT_M

    out = ["# LIBERO evaluation", "", "Success rate (successes/trials run) [95% Wilson interval], "
           f"lifted = share of trials that raised a goal object {LIFT_M * 100:.0f} cm (partial "
           "success), per suite, seen and unseen tasks.", "", *lines, ""]
    out += ["## Per task", "", "| Task | Split | Instruction | " + " | ".join(runs) + " |",
            "|---|---|---|" + "---:|" * len(runs)]
    for task, entry in summary["tasks"].items():
        out.append(f"| {task} | {entry['split']} | {entry['instruction']} | "
                   + " | ".join(cell(entry["runs"].get(r)) for r in runs) + " |")
    out.append("")
    out += failures_table(summary["failures"])
    out += [f"- {n}" for n in notes]
    return "\n".join(out) + "\n"


def failures_table(failures: list[dict[str, Any]]) -> list[str]:
    """Markdown lines counting the unsolved trials by outcome and reason (none: no lines)."""
    if not failures:
        return []
    reasons: dict[str, int] = {}
    for f in failures:
        k = f"{f['status']}: {f['reason']}"
        reasons[k] = reasons.get(k, 0) + 1
    out = ["## Trials not solved", "", "| Outcome | Trials |", "|---|---:|"]
    out += [f"| {k} | {v} |" for k, v in sorted(reasons.items())]
    return [*out, ""]


def bar_plot(summary: dict[str, Any], suites: list[str], out: str | Path, title: str) -> Path:
    """Grouped bars: suite x split on the x axis, one bar per condition / expert embodiment."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = list(summary["averages"])
    groups = [(s, split) for s in suites for split in SPLITS]
    width = 0.8 / max(len(runs), 1)
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(groups)), 3.8), dpi=100)
    x = np.arange(len(groups))
    for k, run in enumerate(runs):
        cond, emb = run.split("/")
        vals, labels = [], []
        for s, split in groups:
            rate = summary["results"].get(s, {}).get(split, {}).get(cond, {}).get(emb)
            ran = bool(rate and rate["trials"])
            vals.append(rate["success_rate"] if ran else np.nan)
            labels.append(f"{rate['successes']}/{rate['trials']}" if ran else "")
        bars = ax.bar(x - 0.4 + width * (k + 0.5), vals, width, label=run)
        ax.bar_label(bars, labels, fontsize=6, padding=1)  # a 0% bar is still visible
    ax.set_xticks(x, [f"{SUITE_TITLES[s]}\n{split}" for s, split in groups], fontsize=8)
    ax.set_ylim(0, 1.12)
    ax.set_ylabel("success rate")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, ncols=min(len(runs), 3))
    return save_png(fig, out)


def save_png(fig, out: str | Path) -> Path:
    """A matplotlib figure as a PNG, written atomically; the figure is closed."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return write_bytes_atomic(out, buf.getvalue())


def _fit_height(frames: np.ndarray, height: int) -> np.ndarray:
    if frames.shape[1] == height:
        return frames
    from PIL import Image

    w = max(2, round(frames.shape[2] * height / frames.shape[1]))
    return np.stack([np.asarray(Image.fromarray(f).resize((w, height), Image.BILINEAR))
                     for f in frames])


def side_by_side(expert: np.ndarray | None, agent: np.ndarray) -> np.ndarray:
    """Expert video (left) beside the agent's rollout (right), the shorter one held at its end."""
    if expert is None or len(expert) == 0:
        expert = np.zeros((1, *agent.shape[1:]), np.uint8)  # no_video: a black panel
    expert = _fit_height(expert, agent.shape[1])
    n = max(len(expert), len(agent))

    def hold(f: np.ndarray) -> np.ndarray:
        return np.concatenate([f, np.repeat(f[-1:], n - len(f), axis=0)]) if len(f) < n else f

    frames = np.concatenate([hold(expert), hold(agent)], axis=2)
    # H.264 with yuv420p needs even sides.
    return frames[:, : frames.shape[1] // 2 * 2, : frames.shape[2] // 2 * 2]


def write_mp4(path: str | Path, frames: np.ndarray, fps: float) -> Path:
    """An H.264 MP4 (pyav), written under a temporary name and renamed into place."""
    import imageio.v3 as iio

    with atomic_file(path, suffix=".mp4") as tmp:
        iio.imwrite(tmp, frames, plugin="pyav", codec="libx264", fps=fps)
    return Path(path)
