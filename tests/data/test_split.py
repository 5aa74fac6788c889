"""The seen / unseen split: by (suite, task index) and by instruction text."""

from vivla.config import SplitParams
from vivla.data.split import SEEN, UNSEEN, TaskSplit, UnseenTask, normalize_instruction


def test_unseen_by_task_index_or_by_instruction_text():
    split = TaskSplit(SplitParams(unseen={"libero_goal": [8]}),
                      unseen=[UnseenTask("libero_goal", 8, "put the bowl on the plate")])
    assert split.of("libero_goal", 8, "anything") == UNSEEN
    assert split.of("libero_goal", 1, "put the bowl on the stove") == SEEN
    # An imported episode without LIBERO metadata is caught by its instruction.
    assert split.of(None, None, "  Put the bowl  on the PLATE ") == UNSEEN
    assert split.of("libero_object", 8, "put the bowl on the stove") == SEEN
    assert split.record()["unseen"] == {"libero_goal": [8]}


def test_unseen_instructions_come_from_libero():
    split = TaskSplit(SplitParams(unseen={"libero_10": [1]}))
    assert [t.instruction for t in split.unseen] == [
        "put both the cream cheese box and the butter in the basket"]


def test_normalize_instruction():
    assert normalize_instruction(" Open\tthe  Drawer ") == "open the drawer"
