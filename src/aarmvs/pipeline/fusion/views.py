"""Per-view inputs of fusion loaded when first asked for, a few held at a time.

Fusion reads each reference's depth, confidence and image once, and its sources' depth maps through a
cache of its own (:mod:`aarmvs.pipeline.fusion.fuse`), so the scene's maps never need to be in memory
together: :class:`LazyViews` is the mapping that :func:`aarmvs.pipeline.fusion.fuse.fuse_scene` takes
in place of a dict, e.g. ``LazyViews(ids, lambda v: torch.from_numpy(read_pfm(path(v))))``.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TypeVar

Value = TypeVar("Value")

#: Views held by default: the reference being fused and the one before it.
HELD_VIEWS = 2


class LazyViews(Mapping[int, Value]):
    """A read-only mapping over ``view_ids`` whose values ``load(view_id)`` makes on first use; at most
    ``held`` values are kept (the least recently used is let go first and loaded again if asked for)."""

    def __init__(self, view_ids: Sequence[int], load: Callable[[int], Value], held: int = HELD_VIEWS) -> None:
        if held < 1:
            raise ValueError(f"held must be at least 1, got {held}")
        self.view_ids = [int(v) for v in view_ids]
        self._known = set(self.view_ids)
        self._load, self._held = load, held
        self._values: OrderedDict[int, Value] = OrderedDict()
        self.loads = 0
        """How many times a value was loaded (a measure of the cache's misses)."""

    def __getitem__(self, view_id: int) -> Value:
        if view_id not in self._known:
            raise KeyError(view_id)
        if view_id in self._values:
            self._values.move_to_end(view_id)
            return self._values[view_id]
        value = self._load(view_id)
        self.loads += 1
        self._values[view_id] = value
        while len(self._values) > self._held:
            self._values.popitem(last=False)
        return value

    def __contains__(self, view_id: object) -> bool:
        return view_id in self._known

    def __iter__(self) -> Iterator[int]:
        return iter(self.view_ids)

    def __len__(self) -> int:
        return len(self.view_ids)
