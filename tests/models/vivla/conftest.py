"""Fixtures for the tiny ViVLA tests; the builders are in tests/models/vivla/tiny_policy.py."""

import pytest

from tests.models.vivla.tiny_policy import make_policy


@pytest.fixture
def tiny_policy():
    return make_policy()
