"""Tiny inputs in the formats the importers read, built in each test's tmp_path;
the builders are in tests/data/io/source_files.py."""

import numpy as np
import pytest

from tests.data.io.source_files import lerobot_episodes, libero_demo, write_lerobot, write_libero


@pytest.fixture
def libero_file(tmp_path):
    """2 demos (5 and 4 frames, 16x16 images) under a libero_object folder."""
    rng = np.random.default_rng(0)
    demos = {"demo_0": libero_demo(rng, 5), "demo_1": libero_demo(rng, 4)}
    path = write_libero(tmp_path / "libero_object" /
                        "pick_up_the_alphabet_soup_and_place_it_in_the_basket_demo.hdf5", demos)
    return path, demos


@pytest.fixture
def lerobot_dir(tmp_path):
    eps = lerobot_episodes(np.random.default_rng(1))
    return write_lerobot(tmp_path / "so100_blocks", eps), eps
