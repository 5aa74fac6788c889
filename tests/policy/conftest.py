"""A synthetic project for the policy stages: a two-embodiment store, pairs, latent labels."""

import pytest

from tests.policy.project import write_project


@pytest.fixture(scope="session")
def policy_project(tmp_path_factory):
    return write_project(tmp_path_factory.mktemp("policy"))
