"""A sweep's variants side by side with the paper's numbers: Table 4's layout and a bar chart.

Input is what ``flows/ablations.py`` collects per variant: its overrides and the metrics
of its ``eval_libero`` run (``metrics/eval_libero.json``: success per suite x split x
condition x expert embodiment). Table 4 of the paper is measured with cross-robot expert
videos, hence UR5e by default; the language / video table is real-robot tasks, so only its
overall rate sits beside ours.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vivla.atomic import write_json_atomic, write_text_atomic
from vivla.eval.protocol import NO_EXPERT
from vivla.eval.report import SPLITS, SUITE_TITLES, cell, save_png

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")

# Table 4 of the paper (seen, unseen) per suite; A3C / temporal-spatial / parallel is the
# default row, repeated in each block.
_DEFAULT_ROW = ((0.95, 0.71), (0.98, 0.73), (0.95, 0.58), (0.90, 0.51))
_TABLE4 = {
    "latent_prediction": {"no_prediction": ((0.91, 0.48), (0.89, 0.55), (0.81, 0.47), (0.76, 0.33)),
                          "genie": ((0.93, 0.65), (0.91, 0.62), (0.87, 0.53), (0.82, 0.41)),
                          "a3c": _DEFAULT_ROW},
    "latent_framework": {
        "no_discriminator": ((0.89, 0.54), (0.91, 0.59), (0.86, 0.45), (0.81, 0.38)),
        "local_discriminator": ((0.93, 0.68), (0.96, 0.69), (0.94, 0.55), (0.87, 0.46)),
        "no_latent_buffer": ((0.92, 0.66), (0.97, 0.70), (0.91, 0.50), (0.86, 0.46)),
        "a3c": _DEFAULT_ROW},
    "masking": {"none": ((0.94, 0.64), (0.98, 0.67), (0.94, 0.54), (0.91, 0.46)),
                "spatial_only": ((0.95, 0.69), (0.97, 0.72), (0.95, 0.56), (0.90, 0.48)),
                "temporal_spatial": _DEFAULT_ROW},
    "decoding": {"autoregressive": ((0.92, 0.63), (0.96, 0.67), (0.93, 0.52), (0.87, 0.35)),
                 "parallel": _DEFAULT_ROW},
}
PAPER_SUITE_RATES: dict[str, dict[str, dict[str, dict[str, float]]]] = {
    sweep: {variant: {suite: dict(zip(SPLITS, rates, strict=True))
                      for suite, rates in zip(SUITES, row, strict=True)}
            for variant, row in variants.items()}
    for sweep, variants in _TABLE4.items()}
# The language / video table: overall success over five real-robot tasks (2 seen, 3 unseen).
PAPER_OVERALL: dict[str, dict[str, float]] = {
    "language_video": {"no_language": 0.76, "no_video": 0.44, "full": 0.80}}


def variant_condition(conditions: list[str]) -> str:
    """The evaluation condition a variant is judged by: its only one, else ``full``."""
    if len(conditions) == 1:
        return conditions[0]
    if "full" not in conditions:
        raise ValueError(f"eval.conditions {conditions}: several conditions and none is 'full'; "
                         "a variant is judged by one condition")
    return "full"


def variant_rates(eval_metrics: dict[str, Any], condition: str, embodiment: str
                  ) -> dict[str, dict[str, dict[str, Any] | None]]:
    """suite -> split -> the rate record (``report.rate_of``) of ``condition`` / ``embodiment``
    (a no_video trial shows no expert: its runs are filed under ``NO_EXPERT``)."""
    if condition == "no_video":
        embodiment = NO_EXPERT
    return {suite: {split: by_split.get(split, {}).get(condition, {}).get(embodiment)
                    for split in SPLITS}
            for suite, by_split in eval_metrics.get("results", {}).items()}


def _paper_cell(sweep: str, variant: str, suite: str, split: str) -> str:
    rate = PAPER_SUITE_RATES.get(sweep, {}).get(variant, {}).get(suite, {}).get(split)
    return "–" if rate is None else f"{rate:.2f}"


def markdown_table(sweep: str, variants: dict[str, dict[str, Any]], embodiment: str) -> str:
    """Rows: variants (the reference first); columns: ours and the paper's, seen / unseen per
    suite. ``variants[name]``: ``overrides``, ``experiment``, ``condition``, ``rates``."""
    suites = [s for s in SUITES if any(s in v["rates"] for v in variants.values())]
    overall = PAPER_OVERALL.get(sweep)
    head = ["Variant", "Overrides"]
    for s in suites:
        head += [f"{SUITE_TITLES[s]} Seen", f"{SUITE_TITLES[s]} Unseen",
                 f"paper {SUITE_TITLES[s]} Seen", f"paper {SUITE_TITLES[s]} Unseen"]
    if overall:
        head.append("paper overall (real robot)")
    lines = ["| " + " | ".join(head) + " |", "|---|---|" + "---:|" * (len(head) - 2)]
    for name, v in variants.items():
        row = [name, "<br>".join(f"`{o}`" for o in v["overrides"]) or "(reference)"]
        if v.get("error"):
            row[1] += f"<br>**failed**: {v['error'][:200]}"
        for s in suites:
            row += [cell(v["rates"].get(s, {}).get(split)) for split in SPLITS]
            row += [_paper_cell(sweep, name, s, split) for split in SPLITS]
        if overall:
            row.append(f"{overall[name]:.2f}" if name in overall else "–")
        lines.append("| " + " | ".join(row) + " |")
    experiments = ", ".join(f"{n}: `{v['experiment']}`" for n, v in variants.items())
    judged = ", ".join(f"{n}: {v['condition']}" for n, v in variants.items())
    return "\n".join([
        f"# Ablation sweep `{sweep}`", "",
        f"Success rate (successes/trials) [95% Wilson interval] with {embodiment} expert videos, "
        "per suite, seen and unseen tasks; a variant is judged by its evaluation condition "
        f"({judged}). "
        "The paper's columns are its Table 4 (or its language / video table) at full scale.",
        "", *lines, "",
        f"DVC experiments (`dvc exp show`, `dvc exp apply <name>`): {experiments}.", ""])


def bar_chart(sweep: str, variants: dict[str, dict[str, Any]], out: str | Path,
              embodiment: str) -> Path:
    """Bars: ours per suite x split, one per variant, with Wilson intervals; the paper's
    rate as a black tick on each bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suites = [s for s in SUITES if any(s in v["rates"] for v in variants.values())]
    groups = [(s, split) for s in suites for split in SPLITS]
    width = 0.8 / max(len(variants), 1)
    fig, ax = plt.subplots(figsize=(max(6, 1.4 * len(groups)), 3.8), dpi=100)
    x = np.arange(len(groups))
    for k, (name, v) in enumerate(variants.items()):
        rates = [v["rates"].get(s, {}).get(split) for s, split in groups]
        vals = [r["success_rate"] if r and r["trials"] else np.nan for r in rates]
        lo = [r["success_rate"] - r["wilson95"][0] if r and r["trials"] else 0 for r in rates]
        hi = [r["wilson95"][1] - r["success_rate"] if r and r["trials"] else 0 for r in rates]
        pos = x - 0.4 + width * (k + 0.5)
        bars = ax.bar(pos, vals, width, yerr=[lo, hi], capsize=2, label=name)
        ax.bar_label(bars, [f"{r['successes']}/{r['trials']}" if r and r["trials"] else ""
                            for r in rates], fontsize=6, padding=1)
        paper = [PAPER_SUITE_RATES.get(sweep, {}).get(name, {}).get(s, {}).get(split, np.nan)
                 for s, split in groups]
        ax.scatter(pos, paper, marker="_", s=200, color="black", zorder=3,
                   label="paper" if k == 0 and not np.all(np.isnan(paper)) else None)
    ax.set_xticks(x, [f"{SUITE_TITLES[s]}\n{split}" for s, split in groups], fontsize=8)
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("success rate")
    ax.set_title(f"ablation {sweep} ({embodiment} expert videos)", fontsize=9)
    ax.legend(fontsize=7, ncols=min(len(variants) + 1, 4))
    return save_png(fig, out)


def write_sweep_report(folder: str | Path, sweep: str, variants: dict[str, dict[str, Any]],
                       embodiment: str) -> dict[str, Path]:
    """``table.md``, ``success.png`` and ``results.json`` (everything the table shows) in
    ``folder``, each written atomically."""
    folder = Path(folder)
    paths = {"table": folder / "table.md", "chart": folder / "success.png",
             "results": folder / "results.json"}
    write_json_atomic(paths["results"], {
        "sweep": sweep, "expert_embodiment": embodiment, "variants": variants,
        "paper_suite_rates": PAPER_SUITE_RATES.get(sweep), "paper_overall": PAPER_OVERALL.get(sweep)})
    write_text_atomic(paths["table"], markdown_table(sweep, variants, embodiment))
    bar_chart(sweep, variants, paths["chart"], embodiment)
    return paths
