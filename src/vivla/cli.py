"""``vivla``: run a pipeline stage with validated params and write its metrics.

    vivla --help                  list the stages
    vivla demos                   run a stage -> metrics/demos.json (and an MLflow run)
    vivla -p params.paper.yaml -s demos.workers=1 demos
    vivla params check [FILE]     validate a params file
    vivla data info STORE         summarize an episode store
    vivla data import-libero FILE... --out STORE       LIBERO HDF5 demos -> store
    vivla data import-lerobot DIR --out STORE --camera SRC=DST ...   LeRobot v3.0 -> store
    vivla data export-lerobot STORE --out DIR          store -> LeRobot v3.0 dataset
    vivla robot run SESSION.yaml --model DIR | --policy scripted|random   real-robot session
    vivla robot report DIR        rewrite a session's report from its trial records
    vivla demos-coverage FILE.jsonl   every demos attempt, outcomes only (resumes FILE)
"""

from __future__ import annotations

import argparse
import json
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
    p_data = sub.add_parser("data", help="inspect, import and export episode stores")
    data_sub = p_data.add_subparsers(dest="action", metavar="ACTION", required=True)
    for action, help_text in (("info", "counts as JSON"), ("sheet", "contact-sheet PNG (--out)"),
                              ("verify", "check the files against the checksums recorded when "
                                         "the store was written and read every row (exit 1 on "
                                         "any problem)")):
        p = data_sub.add_parser(action, help=help_text, description=help_text)
        p.add_argument("store", help="path of the store folder")
        p.add_argument("--out", default=None, help="PNG path for 'sheet' (default: STORE.png)")
    _add_data_io_parsers(data_sub)
    _add_robot_parsers(sub)
    p = sub.add_parser("demos-coverage", help="the demos stage's attempts without cameras, every "
                       "one of max_attempts_per_task, outcomes appended to FILE (resumed)")
    p.add_argument("records", metavar="FILE.jsonl",
                   help="attempt records; the table goes to FILE.md, the summary to FILE.json")
    return parser


# -- vivla robot run | report --------------------------------------------------------------------
def _add_robot_parsers(sub: argparse._SubParsersAction) -> None:
    p_robot = sub.add_parser("robot", help="real-robot evaluation sessions (operator in the loop)")
    robot_sub = p_robot.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = robot_sub.add_parser("run", help="run or resume a session (see "
                             "configs/real_robot.example.yaml)")
    p.add_argument("config", metavar="CONFIG.yaml", help="session file")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--model", metavar="DIR", help="trained ViVLA model folder")
    which.add_argument("--policy", choices=["scripted", "random"],
                       help="harness checks: the scripted demonstrator (sim only), random actions")
    p = robot_sub.add_parser("report", help="rewrite a session's report from its trial records")
    p.add_argument("folder", metavar="DIR", help="the session's output folder")


def _run_robot(args: argparse.Namespace, root: Path) -> int:
    from vivla.eval.policies import PolicyLoadError
    from vivla.eval.real.run import report_folder, run_session_file
    from vivla.eval.real.session import SessionError

    try:
        if args.action == "report":
            metrics = report_folder(args.folder)
        else:
            kind = args.policy or "vivla"
            metrics = run_session_file(args.config, root, kind, args.model)
    except (SessionError, PolicyLoadError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(json.dumps({k: v for k, v in metrics.items() if not isinstance(v, (dict, list))},
                     indent=2))
    return 0


def _run_coverage(args: argparse.Namespace, root: Path) -> int:
    from vivla.data.sources.demos_coverage import CoverageError, run_coverage

    try:
        metrics = run_coverage(load_params(args.params, args.set), root, Path(args.records))
    except CoverageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(Path(args.records).with_suffix(".md").read_text(), end="")
    print(f"{metrics['attempts']} attempts, success rate {metrics['success_rate']:.3f}")
    return 0


# -- vivla data import-libero | import-lerobot | export-lerobot ----------------------------------
DATA_IO_ACTIONS = ("import-libero", "import-lerobot", "export-lerobot")


def _add_data_io_parsers(data_sub: argparse._SubParsersAction) -> None:
    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", required=True, help="output folder (written atomically)")
        p.add_argument("--overwrite", action="store_true", help="replace an existing --out")

    def meta(p: argparse.ArgumentParser, embodiment: str | None) -> None:
        p.add_argument("--embodiment", default=embodiment,
                       help=f"vivla/embodiment of the episodes (default: {embodiment or 'from the data'})")
        p.add_argument("--role", default=None, help="vivla/role: agent or expert (default: agent)")
        p.add_argument("--suite", default=None, help="vivla/suite (default: from the file names)")
        p.add_argument("--split", default=None, help="vivla/split (default: train)")

    p = data_sub.add_parser("import-libero", help="import LIBERO HDF5 demo files into a store")
    p.add_argument("files", nargs="+", metavar="FILE", help="LIBERO *_demo.hdf5 files")
    common(p)
    meta(p, "Panda")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate (default: env_args control_freq, else 20)")
    p.add_argument("--no-flip", action="store_true", help="keep the images as stored (upside down)")
    p = data_sub.add_parser("import-lerobot", help="import a LeRobot v3.0 dataset folder into a store")
    p.add_argument("folder", metavar="DIR", help="LeRobot v3.0 dataset folder")
    common(p)
    meta(p, None)
    p.add_argument("--camera", action="append", default=None, metavar="SRC=DST",
                   help="map an image feature to a store camera, e.g. "
                        "observation.images.front=agentview (repeatable)")
    p.add_argument("--state-key", default="observation.state")
    p.add_argument("--action-key", default="action")
    p.add_argument("--extra", action="append", default=[], metavar="KEY",
                   help="also import this numeric feature as an extra column (repeatable)")
    p = data_sub.add_parser("export-lerobot", help="export a store as a LeRobot v3.0 dataset")
    p.add_argument("store", help="path of the store folder")
    common(p)


def _run_data_io(args: argparse.Namespace) -> int:
    from vivla.data.store import StoreError

    try:
        if args.action == "export-lerobot":
            from vivla.data.io.lerobot_export import export_lerobot

            print(export_lerobot(args.store, args.out, overwrite=args.overwrite))
            return 0
        meta = {"embodiment": args.embodiment, "role": args.role, "suite": args.suite,
                "split": args.split}
        if args.action == "import-libero":
            from vivla.data.io.libero_hdf5 import import_libero_hdf5

            meta = {k: v for k, v in meta.items() if v is not None}
            store = import_libero_hdf5(args.files, args.out, fps=args.fps, flip=not args.no_flip,
                                       overwrite=args.overwrite, **meta)
        else:
            from vivla.data.io.lerobot_import import import_lerobot, parse_camera_mapping

            cameras = None if args.camera is None else parse_camera_mapping(args.camera)
            store = import_lerobot(args.folder, args.out, cameras=cameras,
                                   state_key=args.state_key, action_key=args.action_key,
                                   extra_keys=args.extra, overwrite=args.overwrite, **meta)
        print(json.dumps(store.summary(), indent=2))
    except StoreError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


def run_stage(name: str, params_file: str | None, overrides: list[str], root: Path) -> dict:
    """Load params, run one stage inside an MLflow run, write metrics/<stage>.json."""
    from vivla.tracking import is_main_process, stage_run

    params = load_params(params_file, overrides)
    stage = STAGES[name]
    section = getattr(params, stage.section)
    if params.torch_threads:
        import torch

        torch.set_num_threads(params.torch_threads)
    t0 = time.perf_counter()
    with stage_run(name, params, section, root) as tracker:
        metrics = stage.run(params, root, tracker)
        metrics["stage_seconds"] = time.perf_counter() - t0
        if not is_main_process():
            return metrics  # rank 0 of a multi-process launch writes the metrics
        path = write_json_atomic(root / params.metrics_dir / stage.metrics_file, metrics)
        tracker.log_metrics(metrics)
        tracker.log_artifact(path)
    return metrics


def _info(store, args) -> dict:
    """The store's counts, plus seen / unseen as the params file's split would apply it."""
    from vivla.data.split import TaskSplit

    summary = store.summary()
    path = args.params or "params.yaml"
    if not Path(path).exists():
        return summary
    split = TaskSplit(load_params(path, args.set).split)
    counts: dict[str, int] = {}
    for ep in store.episodes:
        task = int(ep["vivla/suite_task_index"])
        name = split.of(ep["vivla/suite"] or None, task if task >= 0 else None, ep["tasks"][0])
        counts[name] = counts.get(name, 0) + 1
    summary[f"split ({path})"] = dict(sorted(counts.items()))
    return summary


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from vivla.tracking import configure_logging

    configure_logging()
    root = Path(args.root).resolve()
    try:
        if args.command == "params":
            params = load_params(args.file or args.params, args.set)
            print(f"ok: {args.file or args.params or 'params.yaml'} (scale={params.scale})")
            return 0
        if args.command == "robot":
            return _run_robot(args, root)
        if args.command == "demos-coverage":
            return _run_coverage(args, root)
        if args.command == "data" and args.action in DATA_IO_ACTIONS:
            return _run_data_io(args)
        if args.command == "data":
            from vivla.data.store import EpisodeStore, StoreError

            try:
                store = EpisodeStore(args.store)
                if args.action == "sheet":
                    from vivla.data.contact_sheet import contact_sheet

                    out = args.out or f"{str(args.store).rstrip('/')}.png"
                    print(contact_sheet(store, out))
                elif args.action == "verify":
                    report = store.verify()
                    print(json.dumps(report, indent=2))
                    return 0 if report["ok"] else 1
                else:
                    print(json.dumps(_info(store, args), indent=2))
            except StoreError as err:
                print(f"error: {err}", file=sys.stderr)
                return 1
            return 0
        metrics = run_stage(args.command, args.params, args.set, root)
    except ParamsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    from vivla.tracking import is_main_process

    if is_main_process():
        print(json.dumps({k: v for k, v in metrics.items() if not isinstance(v, dict)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
