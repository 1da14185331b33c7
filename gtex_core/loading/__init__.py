"""Mesh files read into the data model: load_mesh, textures, scenes, OBJ objects, companion files.

Mesh files read into the data model: :func:`load_mesh` with its format checks, trimesh reading, repairs and notes
(``load``) and the facts it gathers and words as notes (``notes``), a file's base-colour textures (``textures``)
and, one texture per material, their tiles of one atlas (``tiles``), a glTF node tree or an OBJ's objects as
world-space parts (``scene``, ``obj_objects``) and the companion files a mesh names, kept inside its folder
(``files``).
"""

from . import files, load, notes, obj_objects, scene, textures, tiles
from .files import contained_resolver
from .load import SUPPORTED_EXTENSIONS, check_file, load_mesh
from .notes import LoadFacts, Merge, load_notes
from .textures import NO_UVS, TextureChange

__all__ = [
    "LoadFacts", "Merge", "NO_UVS", "SUPPORTED_EXTENSIONS", "TextureChange", "check_file", "contained_resolver",
    "files", "load", "load_mesh", "load_notes", "notes", "obj_objects", "scene", "textures", "tiles",
]
