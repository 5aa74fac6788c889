"""``vivla``: run a pipeline stage with validated params and write its metrics.

    vivla --help                  list the stages
    vivla demos                   run a stage -> metrics/demos.json (and an MLflow run)
    vivla -p params.paper.yaml -s demos.workers=1 demos
    vivla params check [FILE]     validate a params file
    vivla data info STORE         summarize an episode store
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from vivla.atomic import write_json_atomic
from vivla.config import ParamsError, load_params
from vivla.stages import STAGES


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vivla", description="ViVLA pipeline stages (see dvc.yaml for the DAG).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-p", "--params", default=None,
                        help="params file (default: $VIVLA_PARAMS or params.yaml)")
    parser.add_argument("-s", "--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter, e.g. demos.workers=1 (repeatable)")
    parser.add_argument("--root", default=".", help="project root (outputs are relative to it)")
    sub = parser.add_subparsers(dest="command", metavar="STAGE", required=True)
    for stage in STAGES.values():
        sub.add_parser(stage.name, help=stage.help, description=stage.help)
    p_params = sub.add_parser("params", help="validate a params file")
    p_params.add_argument("action", choices=["check"])
    p_params.add_argument("file", nargs="?", default=None)
    p_data = sub.add_parser("data", help="inspect an episode store")
    p_data.add_argument("action", choices=["info", "sheet"],
                        help="info: counts as JSON; sheet: contact-sheet PNG (--out)")
    p_data.add_argument("store", help="path of the store folder")
    p_data.add_argument("--out", default=None, help="PNG path for 'sheet' (default: STORE.png)")
    return parser


def run_stage(name: str, params_file: str | None, overrides: list[str], root: Path) -> dict:
    """Load params, run one stage inside an MLflow run, write metrics/<stage>.json."""
    from vivla.tracking import stage_run

    params = load_params(params_file, overrides)
    stage = STAGES[name]
    section = getattr(params, stage.section)
    t0 = time.perf_counter()
    with stage_run(name, params, section, root) as tracker:
        metrics = stage.run(params, root, tracker)
        metrics["stage_seconds"] = time.perf_counter() - t0
        path = write_json_atomic(root / params.metrics_dir / stage.metrics_file, metrics)
        tracker.log_metrics(metrics)
        tracker.log_artifact(path)
    return metrics


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    root = Path(args.root).resolve()
    try:
        if args.command == "params":
            params = load_params(args.file or args.params, args.set)
            print(f"ok: {args.file or args.params or 'params.yaml'} (scale={params.scale})")
            return 0
        if args.command == "data":
            from vivla.data.store import EpisodeStore, StoreError

            try:
                store = EpisodeStore(args.store)
                if args.action == "sheet":
                    from vivla.data.contact_sheet import contact_sheet

                    out = args.out or f"{str(args.store).rstrip('/')}.png"
                    print(contact_sheet(store, out))
                else:
                    print(json.dumps(store.summary(), indent=2))
            except StoreError as err:
                print(f"error: {err}", file=sys.stderr)
                return 1
            return 0
        metrics = run_stage(args.command, args.params, args.set, root)
    except ParamsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps({k: v for k, v in metrics.items() if not isinstance(v, dict)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
