"""DVC experiments for a sweep's variants: overrides as ``-S`` arguments, the queue, results.

A variant is a list of overrides in ``vivla -s`` syntax (``vivla.config.apply_overrides``);
DVC takes Hydra's override grammar, which merges a dict into a dict, so the difference
between the params and the variant's params is passed leaf by leaf. Each variant becomes
a named experiment in DVC's queue, run by ``dvc exp run --run-all`` in temporary copies of
the workspace; its results are read back from the experiment's commit.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path
from typing import Any

_KEY = re.compile(r"^[\w\-]+$")


class ExperimentError(RuntimeError):
    """A DVC experiment command failed or an experiment is not what was asked for."""


def hydra_value(value: Any, where: str = "value") -> str:
    """``value`` in the grammar of ``dvc exp run -S`` (Hydra's); strings are quoted, so that
    ``none`` or ``1e-4`` stay strings."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        if "\\" in value or "${" in value or "'" in value:
            raise ExperimentError(f"{where}: {value!r}: a backslash, a quote or '${{' cannot be "
                                  "passed through dvc exp run -S unchanged")
        return f"'{value}'"
    if isinstance(value, list):
        return "[" + ", ".join(hydra_value(v, where) for v in value) + "]"
    if isinstance(value, dict):
        for key in value:
            _check_key(key, where)
        return "{" + ", ".join(f"{k}: {hydra_value(v, f'{where}.{k}')}"
                               for k, v in value.items()) + "}"
    raise ExperimentError(f"{where}: {value!r} ({type(value).__name__}) cannot be passed "
                          "through dvc exp run -S")


def _check_key(key: Any, where: str) -> None:
    if not isinstance(key, str) or not _KEY.match(key):
        raise ExperimentError(f"{where}: key {key!r} cannot be passed through dvc exp run -S")


def dvc_set_args(base: dict[str, Any], variant: dict[str, Any], prefix: str = "") -> list[str]:
    """Sorted ``-S`` overrides that turn params ``base`` into ``variant``: ``key=v`` for a
    changed value, ``+key=v`` for a new key, ``~key`` for a removed one."""
    args: list[str] = []
    for key in sorted(base.keys() - variant.keys()):
        args.append(f"~{prefix}{key}")
    for key in sorted(variant):
        _check_key(key, prefix + key)
        new, name = variant[key], f"{prefix}{key}"
        if key not in base:
            args.append(f"+{name}={hydra_value(new, name)}")
        elif isinstance(new, dict) and isinstance(base[key], dict):
            args += dvc_set_args(base[key], new, name + ".")
        elif new != base[key]:
            if isinstance(new, dict) or isinstance(base[key], dict):
                args += [f"~{name}", f"+{name}={hydra_value(new, name)}"]  # a value became a section
            else:
                args.append(f"{name}={hydra_value(new, name)}")
    return args


def first_difference(got: Any, want: Any, path: str = "") -> str | None:
    """The first key path where two params trees differ (key order aside), or None."""
    if isinstance(got, dict) and isinstance(want, dict):
        for key in sorted(got.keys() | want.keys(), key=str):
            if key not in got or key not in want:
                return (f"{path}{key}: {got.get(key, 'missing')!r} vs "
                        f"{want.get(key, 'missing')!r}")
            if diff := first_difference(got[key], want[key], f"{path}{key}."):
                return diff
        return None
    return None if got == want else f"{path.rstrip('.')}: {got!r} vs {want!r}"


def order_change(base: Any, variant: Any, path: str = "") -> str | None:
    """The first section whose shared keys come in another order in ``variant``: DVC hashes
    params with sorted keys, so such a change reaches no stage."""
    if not (isinstance(base, dict) and isinstance(variant, dict)):
        return None
    shared = [k for k in variant if k in base]
    if shared != [k for k in base if k in variant]:
        return path.rstrip(".") or "(top level)"
    for key in shared:
        if found := order_change(base[key], variant[key], f"{path}{key}."):
            return found
    return None


def experiment_name(sweep: str, variant: str) -> str:
    return f"{sweep}-{variant}"


def dvc(args: list[str], repo_dir: str | Path) -> str:
    """Run ``dvc <args>`` in ``repo_dir`` (waiting for the repository lock); its stdout.
    A failure raises with DVC's own message."""
    out = subprocess.run(["dvc", "--wait-for-lock", *args], cwd=repo_dir, capture_output=True,
                         text=True)
    if out.returncode != 0:
        message = (out.stderr or out.stdout).strip().splitlines()[-5:]
        raise ExperimentError(f"dvc {' '.join(args)} (in {repo_dir}) exited {out.returncode}: "
                              + " / ".join(message))
    return out.stdout


def queue_experiment(repo_dir: str | Path, name: str, set_args: list[str],
                     targets: list[str]) -> None:
    """Queue experiment ``name`` (an earlier one of that name is removed first: DVC's
    run-cache, not the old experiment, keeps what it computed)."""
    try:
        dvc(["exp", "remove", name], repo_dir)
    except ExperimentError as err:
        if "not a valid experiment name" not in str(err):
            raise
    args = ["exp", "run", "--queue", "-n", name]
    for arg in set_args:
        args += ["-S", arg]
    dvc(args + list(targets), repo_dir)


def experiments(repo_dir: str | Path) -> dict[str, dict[str, Any]]:
    """The finished experiments of the workspace's baseline by name: rev, error, params,
    the paths of its metrics files."""
    found: dict[str, dict[str, Any]] = {}
    for row in json.loads(dvc(["exp", "show", "--json"], repo_dir)):
        for exp in row.get("experiments") or []:
            for rev in exp.get("revs") or []:
                data = rev.get("data") or {}
                found[rev["name"]] = {
                    "rev": rev["rev"], "error": rev.get("error"),
                    "params": (data.get("params") or {}).get("params.yaml", {}).get("data", {}),
                    "metrics_files": sorted(data.get("metrics") or {})}
    return found


def experiment_metrics(repo_dir: str | Path, rev: str, files: list[str]
                       ) -> dict[str, dict[str, Any]]:
    """File name -> content of each metrics file in the experiment's commit (``dvc exp
    show`` keeps only the numbers; a table needs the Wilson intervals too)."""
    out = {}
    for path in files:
        shown = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=repo_dir,
                               capture_output=True, text=True)
        if shown.returncode != 0:
            raise ExperimentError(f"experiment commit {rev}: no {path} ({shown.stderr.strip()})")
        out[Path(path).name] = json.loads(shown.stdout)
    return out


def experiment_log(repo_dir: str | Path, name: str, lines: int = 40) -> str:
    """The last ``lines`` of a queued experiment's log (``dvc queue logs``), or why not."""
    try:
        return "\n".join(dvc(["queue", "logs", name], repo_dir).splitlines()[-lines:])
    except ExperimentError as err:
        return str(err)
