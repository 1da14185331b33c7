"""Mesh files read into the data model: load_mesh, textures, scenes, OBJ objects, companion files.

Mesh files read into the data model: :func:`load_mesh` with its format checks, trimesh reading, repairs and notes
(``load``), a file's base-colour textures (``textures``), a glTF node tree or an OBJ's objects as world-space parts
(``scene``, ``obj_objects``) and the companion files a mesh names, kept inside its folder (``files``).
"""

from . import files, load, obj_objects, scene, textures
from .load import (
    NO_UVS,
    SUPPORTED_EXTENSIONS,
    LoadFacts,
    Merge,
    TextureChange,
    check_file,
    contained_resolver,
    load_mesh,
    load_notes,
)

__all__ = [
    "LoadFacts", "Merge", "NO_UVS", "SUPPORTED_EXTENSIONS", "TextureChange", "check_file", "contained_resolver",
    "files", "load", "load_mesh", "load_notes", "obj_objects", "scene", "textures",
]
