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


def vivla_imports(source: str, module: str, is_package: bool) -> set[str]:
    """The vivla modules a source imports, at any depth (function-level imports included)."""
    package = module if is_package else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(source)):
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
    """Files (relative to the repo) of every module the stage function reaches."""
    todo = list(vivla_imports(textwrap.dedent(inspect.getsource(stage.run)), "vivla.stages", False))
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # parent packages run too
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
    assert "src/vivla/config.py" in files  # the defaults of every params section
    missing = sorted(f for f in files
                     if not any(f == d or f.startswith(d.rstrip("/") + "/") for d in deps))
    assert not missing, f"dvc.yaml stage '{name}' misses deps on {missing}"


def test_output_paths_come_from_params():
    from dvc.repo import Repo

    outs = {s.name: {str(Path(o.fs_path).relative_to(ROOT)) for o in s.outs}
            for s in Repo(str(ROOT)).index.stages}
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    assert params["demos"]["output"] in outs["demos"]
    assert params["policy"]["posttrain"]["output"] in outs["posttrain"]
    assert params["eval"]["output"] in outs["eval_libero"]
    assert f"{params['lat']['report_dir']}/latent_space.png" in outs["lat_eval"]
