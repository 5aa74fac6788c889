"""dvc.yaml against the code: every stage depends on every file its code imports."""

import ast
import inspect
import textwrap
from pathlib import Path

import pytest
import yaml

from vivla.stages import STAGES

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"


def module_file(name: str) -> Path | None:
    path = SRC / Path(*name.split("."))
    if (path / "__init__.py").exists():
        return path / "__init__.py"
    return path.with_suffix(".py") if path.with_suffix(".py").exists() else None


def vivla_imports(source: str, module: str, is_package: bool, top_level: bool = False) -> set[str]:
    """The vivla modules a source imports, at any depth (function-level imports included)
    or only at its top level."""
    package = module if is_package else module.rpartition(".")[0]
    found = set()
    tree = ast.parse(source)
    for node in tree.body if top_level else ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            found |= {base} | {f"{base}.{a.name}" for a in node.names}
    return {m for m in found if m.split(".")[0] == "vivla" and module_file(m)}


def stage_files(stage) -> set[str]:
    """Files (relative to the repo) of every module the stage reaches: its entry module's
    imports and the runner's (``vivla <stage>`` is ``cli.run_stage``: threads, MLflow, metrics)."""
    import vivla.cli
    import vivla.stages

    def source(fn):
        return textwrap.dedent(inspect.getsource(fn))

    todo = [stage.module, *vivla_imports(source(vivla.cli.run_stage), "vivla.cli", False),
            "vivla.cli", "vivla.stages"]
    for runner in (vivla.cli, vivla.stages):  # their other functions' imports are not the stage's
        todo += vivla_imports(Path(runner.__file__).read_text(), runner.__name__, False,
                              top_level=True)
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # parent packages run too
        if name in ("vivla.cli", "vivla.stages"):
            continue  # walked above
        path = module_file(name)
        todo += vivla_imports(path.read_text(), name, path.name == "__init__.py")
    return {module_file(m).relative_to(ROOT).as_posix() for m in seen}


DVC_STAGES = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def test_every_stage_of_the_registry_is_in_dvc_yaml():
    assert set(DVC_STAGES) == set(STAGES)


@pytest.mark.parametrize("name", sorted(STAGES))
def test_a_stage_depends_on_every_file_its_code_imports(name):
    deps = [d for d in DVC_STAGES[name]["deps"] if d.startswith("src/")]
    files = stage_files(STAGES[name])
    assert {"src/vivla/config.py", "src/vivla/tracking.py"} <= files  # defaults; the runner
    missing = sorted(f for f in files
                     if not any(f == d or f.startswith(d.rstrip("/") + "/") for d in deps))
    assert not missing, f"dvc.yaml stage '{name}' misses deps on {missing}"


def test_output_paths_come_from_params():
    from dvc.repo import Repo

    with Repo(str(ROOT)) as repo:
        outs = {s.name: {str(Path(o.fs_path).relative_to(ROOT)) for o in s.outs}
                for s in repo.index.stages}
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    assert params["demos"]["output"] in outs["demos"]
    assert params["policy"]["posttrain"]["output"] in outs["posttrain"]
    assert params["eval"]["output"] in outs["eval_libero"]
    assert f"{params['lat']['report_dir']}/latent_space.png" in outs["lat_eval"]


def test_every_stage_can_be_restored_from_the_run_cache():
    """DVC saves no run-cache entry for a stage with a persistent output, or with an uncached
    one that is not a metric or plot (dvc.stage.Stage.run): experiments and the ablation flow
    would then rerun it every time."""
    from dvc.repo import Repo

    with Repo(str(ROOT)) as repo:
        for stage in repo.index.stages:
            uncached = [o.def_path for o in stage.outs
                        if not o.use_cache and not (o.is_metric or o.is_plot)]
            assert not uncached, f"stage {stage.name}: uncached outputs {uncached}"
            assert not [o.def_path for o in stage.outs if o.persist], stage.name
            assert stage.cmd and stage.deps and stage.outs, stage.name  # else none is saved


def test_the_tokenizer_stages_read_every_lat_param_but_the_labelling_choice():
    from vivla.config import LatParams

    wanted = {f"lat.{f}" for f in LatParams.model_fields} - {"lat.label_variant"}
    for stage in ("lat_train", "lat_eval"):
        assert set(DVC_STAGES[stage]["params"]) == wanted, stage
    assert DVC_STAGES["lat_label"]["params"] == ["lat"]
