"""Small tools of every stage: owner-bound caches, grid conventions, memory estimates, model work.

The small tools every stage uses, with no knowledge of meshes or models: caches bounded by bytes whose entries live
as long as their owners (``owned_cache``), UV/pixel/grid conversions and window filters (``grid``), a run's memory
from its sizes (``memory_estimate``) and the count of the model's work (``model_work``).
"""

from . import grid, memory_estimate, model_work, owned_cache

__all__ = [
    "grid", "memory_estimate", "model_work", "owned_cache",
]
