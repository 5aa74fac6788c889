"""Training samples: held-out scenes, state, augmentation."""

import numpy as np
import pytest

from tests.policy.project import policy_params
from vivla.policy.data import random_shift
from vivla.policy.train import dataset, policy_config


def test_random_shift_moves_the_frame_within_its_pad():
    frame = np.zeros((16, 16, 3), np.uint8)
    frame[8, 8] = 255
    seen = set()
    for k in range(50):
        out = random_shift(frame, 2, np.random.default_rng(k))
        assert out.shape == frame.shape
        y, x = np.argwhere(out[..., 0] == 255)[0]
        assert abs(y - 8) <= 2 and abs(x - 8) <= 2
        seen.add((y, x))
    assert len(seen) > 5


def test_holdout_init_states_split_the_seen_agents(policy_project):
    params = policy_params(holdout_init_states=[1], model={"state_dim": 8})
    config = policy_config(params.policy, {"codebook_size": 8, "num_latent_tokens": 2, "horizon": 4})
    train = dataset(params, policy_project, config)
    held = dataset(params, policy_project, config, holdout=True)
    assert not set(train.agent_episodes()) & set(held.agent_episodes())
    assert len(held.agent_episodes()) == 3 and len(train.agent_episodes()) == 6
    sample = train.sample(np.random.default_rng(0), train_mix(), *train.action_stats())
    assert sample.state.shape == (8,)
    # random samples over the whole store: every data file stays read (3x samples/s, README)
    assert train.stores and all(s._cache_files is None for s in train.stores.values())
    with pytest.raises(ValueError, match="init states \\[7\\]"):
        dataset(policy_params(holdout_init_states=[7]), policy_project, config, holdout=True)
    with pytest.raises(ValueError, match="holdout_init_states"):
        dataset(policy_params(), policy_project, config, holdout=True)
    # a held-out scene is not a training input as an expert video either
    import pandas as pd

    eps = pd.read_parquet(policy_project / "data/pairs/episodes.parquet")
    expert_inits = eps.init_state_index.to_numpy()[train.pairs.expert_row.to_numpy()]
    assert (expert_inits != 1).all()


def train_mix():
    from vivla.policy.data import SampleMix

    return SampleMix(0.0, 0.0, 0.0)


def test_a_wrist_view_model_gets_both_cameras_of_the_same_frame(policy_project):
    params = policy_params(model={"wrist_view": True, "action_decoder_context": "act_and_observation"},
                           random_shift_px=0)
    config = policy_config(params.policy, {"codebook_size": 8, "num_latent_tokens": 2, "horizon": 4})
    data = dataset(params, policy_project, config)
    sample = data.sample(np.random.default_rng(0), train_mix(), *data.action_stats())
    assert sample.observation.shape == (2, 32, 32, 3)
    np.testing.assert_array_equal(sample.observation[1], 255 - sample.observation[0])
    shifted = dataset(params.model_copy(update={"policy": params.policy.model_copy(
        update={"random_shift_px": 3})}), policy_project, config, augment=True)
    assert shifted.sample(np.random.default_rng(0), train_mix(),
                          *data.action_stats()).observation.shape == (2, 32, 32, 3)
    from vivla.policy.data import PairDataset

    with pytest.raises(ValueError, match="wrist_image_key"):
        PairDataset(policy_project, "data/pairs", "data/lat_labels", config,
                    "observation.images.agentview", 4, 20.0, wrist_image_key=None)


def test_a_chunk_ends_where_a_recovery_push_left_its_stored_actions(policy_project):
    from tests.policy.project import PUSHED_FRAMES
    from vivla.data import schema

    params = policy_params(model={"action_chunk": 4})
    config = policy_config(params.policy, {"codebook_size": 8, "num_latent_tokens": 2, "horizon": 4})
    data = dataset(params, policy_project, config)
    store = data.store("data/demos")
    pushed = [e for e in range(len(store)) if store.episode_meta(e)["vivla/perturbed_steps"]]
    assert pushed and PUSHED_FRAMES == [3, 4]
    ep = pushed[0]
    # from frame t, action t + j follows the stored actions t .. t + j - 1: none may be pushed
    masks = {t: data.agent_step("data/demos", ep, t)[3].tolist() for t in (0, 1, 3, 4, 5)}
    assert masks == {0: [1, 1, 1, 1], 1: [1, 1, 1, 0], 3: [1, 0, 0, 0], 4: [1, 0, 0, 0],
                     5: [1, 1, 1, 1]}
    clean = next(e for e in range(len(store)) if e not in pushed)
    assert data.agent_step("data/demos", clean, 3)[3].tolist() == [1, 1, 1, 1]
    assert schema.PERTURBED_KEY in store.features
