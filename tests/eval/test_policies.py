import numpy as np
import pytest

import vivla.policy
from vivla.config import EvalPolicyParams
from vivla.eval.policies import PolicyLoadError, RandomPolicy, ScriptedWorkerPolicy, make_policy
from vivla.eval.runner import InWorkerPolicy
from vivla.policy.interface import BatchPolicy


def test_random_policy_is_a_batch_policy_reproducible_per_episode_seed():
    p = RandomPolicy(chunk_size=3, seed=1)
    assert isinstance(p, BatchPolicy)
    p.seed_episode(0, 42)
    p.reset(0, None, "x")
    p.seed_episode(5, 7)
    p.reset(5, None, None)
    first = p.act({0: {}, 5: {}})
    assert first[0].shape == (3, 7) and first[0].dtype == np.float32
    assert np.abs(first[0]).max() <= 1 and set(np.unique(first[0][:, 6])) <= {-1.0, 1.0}
    q = RandomPolicy(chunk_size=3, seed=1)  # episode seed 42 in another slot: same actions
    q.seed_episode(3, 42)
    q.reset(3, None, "x")
    np.testing.assert_array_equal(q.act({3: {}})[3], first[0])
    assert not np.array_equal(first[0], first[5])


def test_factory_builds_each_kind(tmp_path, monkeypatch):
    assert isinstance(make_policy(EvalPolicyParams(kind="random"), tmp_path), RandomPolicy)
    scripted = make_policy(EvalPolicyParams(kind="scripted", chunk_size=2), tmp_path)
    assert isinstance(scripted, ScriptedWorkerPolicy) and isinstance(scripted, InWorkerPolicy)
    assert scripted.chunk_size == 2
    (tmp_path / "models/vivla").mkdir(parents=True)
    seen = []
    monkeypatch.setattr(vivla.policy, "load_policy",
                        lambda path, **kw: seen.append((path, kw)) or "loaded", raising=False)
    p = EvalPolicyParams(kind="vivla", model="models/vivla", actions_per_call=3, binarize_gripper=False)
    assert make_policy(p, tmp_path) == "loaded"
    assert seen == [(tmp_path / "models/vivla", {"actions_per_call": 3, "binarize_gripper": False})]


def test_vivla_kind_errors_name_the_field(tmp_path, monkeypatch):
    with pytest.raises(PolicyLoadError, match=r"eval.policy.model: .*models/none does not exist"):
        make_policy(EvalPolicyParams(kind="vivla", model="models/none"), tmp_path)
    (tmp_path / "m").mkdir()
    monkeypatch.delattr(vivla.policy, "load_policy", raising=False)
    with pytest.raises(PolicyLoadError, match=r"needs vivla.policy.load_policy\(path\)"):
        make_policy(EvalPolicyParams(kind="vivla", model="m"), tmp_path)

