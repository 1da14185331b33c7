"""The mesh data model (GTexMesh), its builder from arrays and the rules of shared texels.

The mesh data model at the bottom of the core: :class:`GTexMesh` (triangles in a normalised render space, UVs, the
file's texture, the transform back to the user's units, the scene's parts) with the small dataclasses of its parts
(``mesh``), the one builder of a valid, normalised instance from arrays with its checks and repair notes
(``build``), the rules of scene instances that share texels (``instances``) and the tangent frames of a UV layout
(``tangents``). It reads no file: :mod:`..loading` does.
"""

from . import build, instances, mesh, tangents
from .build import (
    MAX_COORDINATE,
    MAX_FACES,
    Repairs,
    check_extent,
    mesh_from_arrays,
    repair_notes,
    texture_to_tensor,
)
from .mesh import (
    GTexMesh,
    MaterialNames,
    MaterialTile,
    MeshError,
    MissingUVsError,
    PartialUVs,
    SceneLayout,
    SceneNode,
    welded_vertex_normals,
)

__all__ = [
    "GTexMesh", "MAX_COORDINATE", "MAX_FACES", "MaterialNames", "MaterialTile", "MeshError", "MissingUVsError",
    "PartialUVs", "Repairs", "SceneLayout", "SceneNode", "build", "check_extent", "instances", "mesh",
    "mesh_from_arrays", "repair_notes", "tangents", "texture_to_tensor", "welded_vertex_normals",
]
