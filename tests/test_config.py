from pathlib import Path

import pytest

from vivla.config import ParamsError, load_params, params_hash, parse_params

ROOT = Path(__file__).resolve().parents[1]


def test_default_params_file_is_tiny_scale_and_valid():
    params = load_params(ROOT / "params.yaml")
    assert params.scale == "tiny"
    # one suite keeps `dvc repro` within its budget on 2 cores; its split still has unseen tasks
    assert params.demos.suites == ["libero_object"]
    assert params.split.unseen["libero_object"]
    assert [r.robot for r in params.demos.robots] == ["Panda", "UR5e"]


def test_paper_params_file_validates_with_the_same_models():
    params = load_params(ROOT / "params.paper.yaml")
    assert params.scale == "paper"
    assert set(params.demos.suites) == {"libero_spatial", "libero_object", "libero_goal", "libero_10"}
    tiny = load_params(ROOT / "params.yaml")
    # Same keys, different values: the paper scale is a config, never a fork.
    assert tiny.model_dump().keys() == params.model_dump().keys()


def _yaml_keys(d, prefix=""):
    out = set()
    for k, v in d.items():
        out.add(prefix + str(k))
        if isinstance(v, dict) and k not in ("variants", "unseen"):   # named entries may differ
            out |= _yaml_keys(v, f"{prefix}{k}.")
    return out


def test_the_three_scales_spell_out_the_same_keys():
    """tiny, cpu and paper files each write every key, so a departure is visible side by side."""
    import yaml

    keys = {f: _yaml_keys(yaml.safe_load((ROOT / f).read_text()))
            for f in ("params.yaml", "params.cpu.yaml", "params.paper.yaml")}
    assert keys["params.yaml"] == keys["params.cpu.yaml"] == keys["params.paper.yaml"]
    cpu = load_params(ROOT / "params.cpu.yaml")
    assert cpu.scale == "cpu"
    # the cpu scale evaluates seen tasks from scenes no demonstration started from
    agent = next(r for r in cpu.demos.robots if r.role == "agent")
    assert agent.first_init_state >= cpu.eval.trials_per_task
    # ... and no failed attempt wraps past init 49 into them (attempt k uses (first + k) mod 50)
    assert agent.first_init_state + cpu.demos.max_attempts_per_task <= 50
    assert all(agent.first_init_state <= i < agent.first_init_state + agent.episodes_per_task
               for i in cpu.policy.holdout_init_states)


def _write(tmp_path, text):
    path = tmp_path / "params.yaml"
    path.write_text(text)
    return path


def test_typo_names_the_key_the_allowed_keys_and_the_closest_match(tmp_path):
    path = _write(tmp_path, "demos:\n  max_attempts_per_tsk: 3\n")
    with pytest.raises(ParamsError) as err:
        load_params(path)
    msg = str(err.value)
    assert str(path) in msg
    assert "unknown key 'demos.max_attempts_per_tsk'" in msg
    assert "did you mean 'demos.max_attempts_per_task'" in msg
    assert "allowed keys here:" in msg and "workers" in msg


def test_wrong_type_and_out_of_range_and_bad_choice(tmp_path):
    path = _write(tmp_path, "sim:\n  image_size: big\ndemos:\n  workers: 0\n  robots: [{robot: Kuka}]\n")
    with pytest.raises(ParamsError) as err:
        load_params(path)
    msg = str(err.value)
    assert "'sim.image_size'" in msg and "'big'" in msg
    assert "'demos.workers'" in msg and "greater than or equal to 1" in msg
    assert "'demos.robots.0.robot'" in msg and "'Panda' or 'UR5e'" in msg


def test_unknown_top_level_section(tmp_path):
    with pytest.raises(ParamsError, match="unknown key 'demo'.*did you mean 'demos'"):
        load_params(_write(tmp_path, "demo: {}\n"))


def test_overrides_apply_and_are_validated(tmp_path):
    path = _write(tmp_path, "demos:\n  workers: 2\n")
    assert load_params(path, ["demos.workers=1"]).demos.workers == 1
    with pytest.raises(ParamsError, match="demos.workers"):
        load_params(path, ["demos.workers=-3"])
    with pytest.raises(ParamsError, match="not of the form"):
        load_params(path, ["demos.workers"])


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ParamsError, match="not found"):
        load_params(tmp_path / "nope.yaml")
    with pytest.raises(ParamsError, match="not valid YAML"):
        load_params(_write(tmp_path, "demos: [\n"))


def test_params_hash_is_stable_and_sensitive():
    a, b = parse_params({}), parse_params({"demos": {"seed": 1}})
    assert params_hash(a.demos) == params_hash(parse_params({}).demos)
    assert params_hash(a.demos) != params_hash(b.demos)


def test_split_and_robots_are_validated(tmp_path):
    path = _write(tmp_path, "split:\n  unseen: {libero_goal: [3, 3]}\n"
                  "demos:\n  robots: [{robot: Panda}, {robot: Panda}]\n")
    with pytest.raises(ParamsError) as err:
        load_params(path)
    msg = str(err.value)
    assert "'split.unseen'" in msg and "libero_goal must be unique" in msg
    assert "'demos.robots'" in msg and "each robot may appear once" in msg
    split = load_params(ROOT / "params.yaml").split
    assert all(len(v) == 2 for v in split.unseen.values()) and len(split.unseen) == 4
    assert split.is_unseen("libero_goal", 8) and not split.is_unseen("libero_goal", 0)
    assert not split.is_unseen(None, None)


def test_tokenizer_params_mirror_the_model_config():
    import inspect

    from vivla.config import LatModelParams
    from vivla.models.latent_action import LatentActionConfig

    init = inspect.signature(LatentActionConfig.__init__).parameters
    # the normalisation is not a knob: ImageNet's, or the pretrained DINOv2 folder's
    assert set(LatModelParams.model_fields) == set(init) - {"self", "kwargs", "image_mean",
                                                            "image_std"}
    cfg = LatentActionConfig(**LatModelParams().model_dump())
    assert cfg.codebook_size == 16 and cfg.dinov2["patch_size"] == 8


def test_training_launcher_must_start_vivla_and_dvc_yaml_uses_it(tmp_path):
    assert parse_params({"policy": {"launcher": "torchrun --nproc_per_node 8 -m vivla.cli"}})
    with pytest.raises(ParamsError, match=r"'policy.launcher'.*must end in `vivla`"):
        parse_params({"policy": {"launcher": "python train.py"}})
    import yaml

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    assert stages["pretrain"]["cmd"] == "${policy.launcher} pretrain"
    assert stages["posttrain"]["cmd"] == "${policy.launcher} posttrain"


@pytest.mark.parametrize("name", ["params.yaml", "params.cpu.yaml", "params.paper.yaml"])
def test_each_scale_holds_the_papers_ablation_sweeps(name):
    from vivla.config import apply_overrides, read_yaml_mapping

    params = load_params(ROOT / name)
    sweeps = params.ablations
    # Table 4 (a)-(d) and the language / video table, each with its reference first
    assert list(sweeps) == ["latent_prediction", "latent_framework", "masking", "decoding",
                            "language_video"]
    assert list(sweeps["decoding"]) == ["parallel", "autoregressive"]
    assert all(overrides == [] for sweep, variants in sweeps.items() if sweep != "language_video"
               for overrides in list(variants.values())[:1])
    # a variant's overrides give the params it names
    raw = read_yaml_mapping(ROOT / name)
    variant = parse_params(apply_overrides(raw, sweeps["masking"]["none"]))
    assert variant.policy.model.temporal_mask_max == variant.policy.model.spatial_mask_max == 0
    genie = parse_params(apply_overrides(raw, sweeps["latent_prediction"]["genie"]))
    assert genie.lat.labelling_variant == "genie"          # the genie tokenizer labels the data
    assert list(genie.lat.variants) == list(params.lat.variants)  # both still trained
    framework = parse_params(apply_overrides(raw, sweeps["latent_framework"]["no_discriminator"]))
    assert framework.lat.variants["a3c"].discriminator == "none"
    assert framework.lat.variants["genie"] == params.lat.variants["genie"]
    assert parse_params(apply_overrides(raw, sweeps["decoding"]["autoregressive"])
                        ).policy.model.decoding == "autoregressive"


def test_the_labelling_variant_must_be_one_that_is_trained():
    with pytest.raises(ParamsError, match="label_variant 'vqvae' is not one of the variants"):
        parse_params({"lat": {"label_variant": "vqvae"}})


def test_a_bad_ablation_override_is_named_when_the_file_is_read(tmp_path):
    base = (ROOT / "params.yaml").read_text()
    path = _write(tmp_path, base.replace("policy.model.decoding=autoregressive",
                                         "policy.model.decodng=autoregressive"))
    with pytest.raises(ParamsError, match=r"(?s)ablations\.decoding\.autoregressive.*unknown key "
                                          r"'policy\.model\.decodng'"):
        load_params(path)
    path = _write(tmp_path, base.replace("policy.model.decoding=autoregressive",
                                         "policy.model.decoding=sideways"))
    with pytest.raises(ParamsError, match=r"(?s)ablations\.decoding\.autoregressive.*'policy\.model\.decoding': Input"):
        load_params(path)
    path = _write(tmp_path, base.replace("policy.model.decoding=autoregressive",
                                         "policy.model.decoding"))
    with pytest.raises(ParamsError, match=r"(?s)ablations\.decoding\.autoregressive.*key\.path=value"):
        load_params(path)


def test_only_pretraining_is_sharded():
    from pydantic import ValidationError

    from vivla.config import PolicyTrainParams, PosttrainParams

    assert PolicyTrainParams(sharding="fsdp").sharding == "fsdp"
    with pytest.raises(ValidationError, match="post-training is not sharded"):
        PosttrainParams(sharding="fsdp")
    assert load_params(ROOT / "params.paper.yaml").policy.pretrain.sharding == "fsdp"
