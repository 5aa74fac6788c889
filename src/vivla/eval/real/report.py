"""A session's outputs: metrics JSON, the Markdown table (tasks x seen / unseen), a bar plot.

The paper's real-world table lists each task's success rate over 10 human-judged
trials, seen and unseen tasks apart, and the mean of each group; this is that table
for one policy. Rates and cells come from ``vivla.eval.report``.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from vivla.atomic import write_json_atomic, write_text_atomic
from vivla.eval.report import SPLITS, cell, failures_table, rate_of, save_png


def summarize(records: Iterable) -> dict[str, Any]:
    """Success per task and per split (seen / unseen), control timing, the unsolved trials."""
    recs = list(records)
    tasks: dict[str, list] = {}
    for r in recs:
        tasks.setdefault(r.task, []).append(r)
    per_task = {name: {"split": g[0].split, "instruction": g[0].instruction, **rate_of(g)}
                for name, g in tasks.items()}
    ran = [r for r in recs if r.ran]
    return {
        "tasks": per_task,
        "averages": {s: rate_of([r for r in recs if r.split == s]) for s in SPLITS},
        "success_rate": sum(r.success for r in ran) / len(ran) if ran else None,
        "trials": len(recs), "trials_run": len(ran), "successes": sum(r.success for r in ran),
        "errors": sum(r.status == "error" for r in ran),
        "skipped": len(recs) - len(ran),
        "control": {"steps": sum(r.steps for r in recs),
                    "overruns": sum(r.overruns for r in recs),
                    "trials_with_overruns": sum(r.overruns > 0 for r in recs),
                    "max_late_s": max((r.max_late_s for r in recs), default=0.0),
                    "clipped_steps": sum(r.clipped_steps for r in recs),
                    "limited_steps": sum(r.limited_steps for r in recs)},
        "failures": [{"key": r.key, "status": r.status, "steps": r.steps, "reason": r.reason}
                     for r in recs if not r.success],
    }


def markdown_table(summary: dict[str, Any], policy: str, notes: list[str] = ()) -> str:
    lines = ["# Real-robot evaluation", "",
             f"Policy: {policy}. Success rate (successes/trials run) per task, as judged by the "
             "operator; a task's rate sits in its split's column.", "",
             "| Task | Instruction | Seen | Unseen |", "|---|---|---:|---:|"]
    for name, t in summary["tasks"].items():
        cells = [cell(t) if t["split"] == s else "" for s in SPLITS]
        lines.append(f"| {name} | {t['instruction']} | " + " | ".join(cells) + " |")
    lines.append("| **Average** | | " + " | ".join(cell(summary["averages"][s]) for s in SPLITS)
                 + " |")
    c = summary["control"]
    lines += ["", "## Control", "", f"- {c['steps']} control steps; {c['overruns']} late ticks "
              f"in {c['trials_with_overruns']} trial(s), worst {c['max_late_s'] * 1000:.1f} ms "
              "late", f"- safety layer: {c['clipped_steps']} step(s) clipped to the bounds, "
              f"{c['limited_steps']} step(s) rate-limited", ""]
    lines += failures_table(summary["failures"])
    lines += [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def bar_plot(summary: dict[str, Any], out: str | Path, title: str) -> Path:
    """One bar per task (coloured by split) and the seen / unseen means, labelled k/n."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    colours = {"seen": "tab:green", "unseen": "tab:red"}
    names = list(summary["tasks"]) + [f"mean {s}" for s in SPLITS]
    rates = [*summary["tasks"].values(), *(summary["averages"][s] for s in SPLITS)]
    splits = [t["split"] for t in summary["tasks"].values()] + list(SPLITS)
    fig, ax = plt.subplots(figsize=(max(5, 0.7 * len(names)), 3.8), dpi=100)
    x = np.arange(len(names))
    vals = [r["success_rate"] if r["trials"] else np.nan for r in rates]
    bars = ax.bar(x, vals, 0.7, color=[colours[s] for s in splits],
                  hatch=["" if i < len(summary["tasks"]) else "//" for i in range(len(names))])
    ax.bar_label(bars, [f"{r['successes']}/{r['trials']}" if r["trials"] else "" for r in rates],
                 fontsize=7, padding=1)  # a 0% bar is still visible
    ax.set_xticks(x, names, fontsize=7, rotation=30, ha="right")
    ax.set_ylim(0, 1.12)
    ax.set_ylabel("success rate")
    ax.set_title(title, fontsize=9)
    ax.legend(handles=[Patch(color=c, label=s) for s, c in colours.items()],
              fontsize=7)
    return save_png(fig, out)


def write_report(records: Iterable, out_dir: str | Path, policy: str,
                 notes: list[str] = ()) -> dict[str, Any]:
    """metrics.json, table.md and success.png in ``out_dir``; returns the metrics."""
    out_dir = Path(out_dir)
    summary = summarize(records)
    table = write_text_atomic(out_dir / "table.md", markdown_table(summary, policy, notes))
    plot = bar_plot(summary, out_dir / "success.png", f"Real-robot success, {policy}")
    metrics = {**summary, "policy": policy, "table": str(table), "plot": str(plot)}
    write_json_atomic(out_dir / "metrics.json", metrics)
    return metrics
