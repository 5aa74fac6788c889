import inspect
from importlib import import_module

import pytest

from vivla.stages import STAGES


@pytest.mark.parametrize("name", sorted(STAGES))
def test_every_stage_entry_is_a_function_of_params_root_and_tracker(name):
    stage = STAGES[name]
    module, _, function = stage.entry.partition(":")
    fn = getattr(import_module(module), function)
    assert list(inspect.signature(fn).parameters)[:3] == ["params", "root", "tracker"]
    assert stage.metrics_file.endswith(".json") and stage.name == name
