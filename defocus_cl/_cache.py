"""One small least-recently-used cache, shared by the modules that keep a few recent results
(footprints, convolution plans, backends per injected queue)."""
from __future__ import annotations

from collections import OrderedDict


class LRU:
    """A mapping that keeps the ``size`` most recently used entries.

    >>> c = LRU(2)
    >>> c.put("a", 1); c.put("b", 2); c.get("a")
    1
    >>> c.put("c", 3)   # "b" was used least recently
    >>> sorted(c.keys())
    ['a', 'c']
    """

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"LRU size must be >= 1, got {size!r}")
        self.size = int(size)
        self._items: OrderedDict = OrderedDict()

    def get(self, key, default=None):
        """The value of ``key`` (it becomes the most recent), else ``default``."""
        try:
            self._items.move_to_end(key)
        except KeyError:
            return default
        return self._items[key]

    def put(self, key, value):
        self._items[key] = value
        self._items.move_to_end(key)
        while len(self._items) > self.size:
            self._items.popitem(last=False)

    def keys(self):
        return self._items.keys()

    def clear(self):
        self._items.clear()

    def __len__(self):
        return len(self._items)
