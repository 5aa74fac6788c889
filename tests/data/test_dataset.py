import numpy as np
import pytest

from tests.data.episodes import AGENT, make_episode, write
from vivla.data.dataset import FrameWindowDataset


@pytest.fixture
def store(tmp_path):
    rng = np.random.default_rng(1)
    eps = [make_episode(rng, 10, "a"), make_episode(rng, 4, "b")]
    return write(tmp_path / "store", eps), eps


def test_pairs_at_offsets_stay_inside_episodes(store):
    st, eps = store
    ds = FrameWindowDataset(st, offsets=(0, 5))
    # anchors t with t + 5 < length: 5 in the first episode, none in the second
    assert len(ds) == 5
    item = ds[3]
    assert item[AGENT].shape == (2, 12, 16, 3)
    np.testing.assert_array_equal(item[AGENT].numpy(), eps[0].frames[AGENT][[3, 8]])
    np.testing.assert_array_equal(item["action"].numpy(), eps[0].action[[3, 8]])


def test_negative_offsets_and_stride_for_clips(store):
    st, eps = store
    ds = FrameWindowDataset(st, offsets=(-2, 0), stride=3, image_keys=[AGENT], vector_keys=[])
    anchors = [(int(ds[i]["episode_index"]), int(ds[i]["frame_index"])) for i in range(len(ds))]
    assert anchors == [(0, 2), (0, 5), (0, 8), (1, 2)]
    clip = FrameWindowDataset(st, offsets=range(0, 10, 3), episodes=[0], stride=100)
    assert len(clip) == 1 and clip[0][AGENT].shape[0] == 4


def test_unknown_key_is_named(store):
    with pytest.raises(KeyError, match="no feature 'observation.images.top'"):
        FrameWindowDataset(store[0], image_keys=["observation.images.top"])
