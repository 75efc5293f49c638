"""A read-only sequence whose entries are built on first access (the batched results).

The batched entry points (:func:`~rdverify.pipelines.attack.attack_stacked`,
:func:`~rdverify.pipelines.defense.defend_attacked`) certify every answer on the stacked arrays
before they return; what they defer is only the making of each :class:`Attack` / :class:`Defense`
object from those certified arrays (by the one constructor of each), which a caller that reads
the stacked arrays themselves (the throughput benchmark's bound quantities) never needs.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Generic, TypeVar, overload

T = TypeVar("T")


class LazyResults(Sequence[T], Generic[T]):
    """``items`` with each ``None`` replaced, on first access, by ``build(i)`` (kept thereafter)."""

    def __init__(self, items: list[T | None], build: Callable[[int], T]) -> None:
        self._items = items
        self._build = build

    def __len__(self) -> int:
        return len(self._items)

    @overload
    def __getitem__(self, i: int) -> T: ...

    @overload
    def __getitem__(self, i: slice) -> list[T]: ...

    def __getitem__(self, i: int | slice) -> T | list[T]:
        if isinstance(i, slice):
            return [self[j] for j in range(len(self._items))[i]]
        item = self._items[i]
        if item is None:
            item = self._build(range(len(self._items))[i])
            self._items[i] = item
        return item

    def __iter__(self) -> Iterator[T]:
        return (self[i] for i in range(len(self._items)))

    def built(self, i: int) -> bool:
        """Whether entry i exists already (given, or built by an earlier access)."""
        return self._items[i] is not None
