"""vivla.experiments: a variant's overrides reach DVC as -S arguments that give exactly its
params (checked through DVC's own Hydra code), and what cannot be passed is refused."""

from pathlib import Path

import pytest
import yaml

from vivla.config import apply_overrides, load_yaml, parse_params, read_yaml_mapping
from vivla.experiments import (
    ExperimentError,
    dvc_set_args,
    first_difference,
    hydra_value,
    order_change,
)

ROOT = Path(__file__).resolve().parents[1]


def test_overrides_become_leaf_diffs():
    base = {"lat": {"variants": {"a3c": {}, "genie": {"cycle": False}}, "steps": 10},
            "eval": {"conditions": ["full"], "seen_conditions": ["full"]}}
    variant = apply_overrides(base, ["lat.variants={genie: {cycle: false, discriminator: none}}",
                                     "eval.seen_conditions=null", "policy.model.decoding=x"])
    assert dvc_set_args(base, variant) == [
        "eval.seen_conditions=null", "~lat.variants.a3c",
        "+lat.variants.genie.discriminator='none'", "+policy={model: {decoding: 'x'}}"]
    assert hydra_value(["a", 1e-4, True, None, -2]) == "['a', 0.0001, true, null, -2]"
    assert first_difference({"a": {"b": 1}}, {"a": {"b": 2}}) == "a.b: 1 vs 2"
    assert first_difference({"a": {"b": 1}}, {"a": {"b": 1}}) is None


@pytest.mark.parametrize("value", ["a\\b", "${x}", "it's", {"a b": 1}, {1: 2}, (1, 2)])
def test_what_dvc_would_change_is_refused(value):
    with pytest.raises(ExperimentError, match="cannot be passed"):
        hydra_value(value, "lat.x")


def test_a_reordering_is_found():
    base = {"lat": {"variants": {"a3c": {}, "genie": {}}}}
    assert order_change(base, {"lat": {"variants": {"genie": {}, "a3c": {}}}}) == "lat.variants"
    assert order_change(base, {"lat": {"variants": {"a3c": {}, "genie": {}, "x": {}}}}) is None


@pytest.mark.parametrize("name", ["params.yaml", "params.cpu.yaml", "params.paper.yaml"])
def test_every_variant_of_every_sweep_survives_dvcs_hydra(name, tmp_path):
    from dvc.utils.hydra import apply_overrides as dvc_apply

    base = read_yaml_mapping(ROOT / name)
    params = parse_params(base, name)
    for sweep, variants in params.ablations.items():
        for variant, overrides in variants.items():
            want = apply_overrides(base, overrides)
            assert order_change(base, want) is None, (sweep, variant)
            path = tmp_path / f"{sweep}-{variant}.yaml"
            path.write_text(yaml.safe_dump(base, sort_keys=False))
            dvc_apply(path, dvc_set_args(base, want))
            got = parse_params(load_yaml(path.read_text()), str(path)).model_dump()
            assert first_difference(got, parse_params(want).model_dump()) is None, (sweep, variant)
