"""A least-recently-used cache bounded by bytes whose entries live only as long as the objects that use them.

The texel geometry and UV unwraps are costly to recompute and large (a 4096² texel geometry is ~0.5 GB), so they
are cached, but not for the process lifetime: each entry records its *owners*, the values it was computed for
(a GTexMesh that ComfyUI's output cache holds as a node's result). When the host drops those values (its cache
evicts them, or "Free model and node cache" / ``/free`` resets the executor), the entry goes with them, and the
whole cache never holds more than ``max_bytes``.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import threading
import weakref
from collections.abc import Hashable
from typing import Any

import torch


def tensor_bytes(*values: Any) -> int:
    """Bytes held by the tensors in ``values`` (tensors, or dataclasses / tuples / lists of them)."""
    total = 0
    for v in values:
        if isinstance(v, torch.Tensor):
            total += v.element_size() * v.nelement()
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            total += tensor_bytes(*(getattr(v, f.name) for f in dataclasses.fields(v)))
        elif isinstance(v, (tuple, list)):
            total += tensor_bytes(*v)
    return total


#: Every cache made, so that :func:`owned_bytes` can ask them all (weakly: a dropped cache drops out).
_CACHES: weakref.WeakSet = weakref.WeakSet()


def owned_bytes(owner: object) -> int:
    """Bytes of every cache's entries that ``owner`` keeps alive, each entry shared evenly among its owners."""
    return sum(cache.share_of(owner) for cache in list(_CACHES))


@dataclasses.dataclass
class _Entry:
    value: Any
    nbytes: int
    owners: set[int]


class OwnedCache:
    """``get(key, owner)`` / ``put(key, value, owner)``; ``owner`` must support weak references."""

    def __init__(self, name: str, max_bytes: int):
        self.name = name
        self.max_bytes = int(max_bytes)
        self._entries: collections.OrderedDict[Hashable, _Entry] = collections.OrderedDict()
        self._lock = threading.Lock()
        # owners that died while the lock was held (a finalizer can run inside any allocation, even in a locked
        # section of this thread): released when the lock is let go
        self._dead: collections.deque[tuple[Hashable, int]] = collections.deque()
        _CACHES.add(self)

    def __len__(self) -> int:
        with self._locked():
            return len(self._entries)

    @property
    def nbytes(self) -> int:
        with self._locked():
            return sum(e.nbytes for e in self._entries.values())

    def share_of(self, owner: object) -> float:
        """Bytes of the entries ``owner`` holds, each split evenly among its owners (what dropping it frees when
        the others go too)."""
        oid = id(owner)
        with self._locked():
            return sum(e.nbytes / len(e.owners) for e in self._entries.values() if oid in e.owners)

    def get(self, key: Hashable, owner: object) -> Any | None:
        with self._locked():
            entry = self._entries.get(key)
            if entry is None:
                return None
            self._entries.move_to_end(key)
            self._own(key, entry, owner)
            return entry.value

    def put(self, key: Hashable, value: Any, owner: object, nbytes: int | None = None) -> Any:
        """Store ``value`` (returned as is); a value larger than the whole budget is not stored."""
        size = tensor_bytes(value) if nbytes is None else int(nbytes)
        with self._locked():
            self._entries.pop(key, None)
            if size > self.max_bytes:
                return value
            entry = _Entry(value, size, set())
            self._entries[key] = entry
            self._own(key, entry, owner)
            total = sum(e.nbytes for e in self._entries.values())
            while total > self.max_bytes:
                _, evicted = self._entries.popitem(last=False)
                total -= evicted.nbytes
        return value

    def clear(self) -> None:
        with self._locked():
            self._entries.clear()

    @contextlib.contextmanager
    def _locked(self):
        with self._lock:
            self._release_dead()
            yield
            self._release_dead()

    def _own(self, key: Hashable, entry: _Entry, owner: object) -> None:
        oid = id(owner)
        if oid not in entry.owners:
            entry.owners.add(oid)
            # the callback holds neither the owner nor the entry (an evicted entry must be free to go)
            weakref.finalize(owner, self._owner_died, key, oid)

    def _owner_died(self, key: Hashable, oid: int) -> None:
        self._dead.append((key, oid))
        if self._lock.acquire(blocking=False):  # else the holder releases it on its way out
            try:
                self._release_dead()
            finally:
                self._lock.release()

    def _release_dead(self) -> None:
        while self._dead:
            key, oid = self._dead.popleft()
            entry = self._entries.get(key)
            if entry is not None and oid in entry.owners:
                entry.owners.discard(oid)
                if not entry.owners:
                    del self._entries[key]
