"""LazyViews: values made on first use, a bounded number held, a read-only mapping over the ids."""

from __future__ import annotations

import pytest

from aarmvs.pipeline.fusion.views import LazyViews


def test_values_are_loaded_on_first_use_and_the_least_recent_let_go():
    made = []

    def load(view_id: int) -> str:
        made.append(view_id)
        return f"value {view_id}"

    views = LazyViews([4, 2, 9], load, held=2)
    assert list(views) == [4, 2, 9] and len(views) == 3 and 2 in views and 5 not in views and made == []
    assert views[4] == "value 4" and views[2] == "value 2" and views[4] == "value 4"
    assert made == [4, 2]  # 4 again: held
    assert views[9] == "value 9"  # lets 2 go (4 was used more recently)
    assert views[4] == "value 4" and made == [4, 2, 9]
    assert views[2] == "value 2" and made == [4, 2, 9, 2] and views.loads == 4
    with pytest.raises(KeyError):
        views[5]
    assert dict(views.items()) == {4: "value 4", 2: "value 2", 9: "value 9"}
    with pytest.raises(ValueError):
        LazyViews([1], load, held=0)
