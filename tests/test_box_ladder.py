"""The box ladder's outcome of a member (`studies/box_ladder/ladder.py`): from its summary and
its `incomplete.txt`."""

import pytest
from helpers import study_module


@pytest.fixture(scope="module")
def ladder():
    return study_module("studies/box_ladder/ladder.py")


@pytest.mark.parametrize("summary, incomplete, outcome", [
    (None, None, "running"),
    (None, "its checkpoints were lost", "incomplete"),
    ({"error": "stopped at step 1200: the largest overlap 5.1% of a radius"}, None, "jammed"),
    ({"error": "non-finite positions"}, None, "stopped"),
    ({"drag_mean": 1.0}, None, "steady"),
    ({"drag_mean": 1.0}, "a note left behind", "steady"),  # a summary wins
])
def test_member_outcome(ladder, summary, incomplete, outcome):
    assert ladder.member_outcome(summary, incomplete) == outcome


def test_the_paper_box_seed_0_is_marked_incomplete(ladder):
    members = [m for m in ladder.load() if m["folder"].startswith("paper/")]
    assert len(members) == 1 and "checkpoints" in members[0]["incomplete"]
    assert ladder.member_row(members[0])["outcome"] == "incomplete"
