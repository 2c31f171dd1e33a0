"""The test tiers: conftest.py refuses a collection where a test outside the slow tier reaches a slow fixture."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from .conftest import pytest_collection_modifyitems
from .helpers import SLOW_FIXTURES


@dataclass
class FakeItem:
    nodeid: str
    fixturenames: list[str]
    marks: list[str] = field(default_factory=list)

    def get_closest_marker(self, name: str) -> object | None:
        return name if name in self.marks else None


def test_a_slow_fixture_reached_from_an_unmarked_test_is_a_collection_error_naming_both():
    items = [FakeItem("t.py::fast", ["tmp_path"]), FakeItem("t.py::marked", ["ingested"], ["slow"]),
             FakeItem("t.py::leaks", ["tmp_path", "ingested", "drive30"])]
    with pytest.raises(pytest.UsageError, match=r"tests not marked slow use a slow fixture .*: t\.py::leaks "
                                                r"\(uses ingested\)$"):
        pytest_collection_modifyitems(None, items)  # type: ignore[arg-type]


def test_marked_tests_and_tests_of_fast_fixtures_pass():
    items = [FakeItem("a", ["ingested", "exported"], ["slow"]), FakeItem("b", ["tiny_dataset"])]
    pytest_collection_modifyitems(None, items)  # type: ignore[arg-type]
    assert {"ingested", "drive_fused", "exported"} <= SLOW_FIXTURES
