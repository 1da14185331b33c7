"""Host-agnostic GenesisTex core: the geometry engine, the sampling math and the evaluation.

Pure torch (+ numpy, trimesh, xatlas, kornia); never imports ComfyUI or the headless layer. Its rooms, bottom to
top, each a subpackage whose ``__init__`` is its public face (docs/development.md, "The core's rooms"; the order is
held by tests/core/test_architecture.py):

- :mod:`.errors`     the one base error (`GTexError`) every room's errors derive from
- :mod:`.support`    owner-bound caches, image-grid conventions, memory estimates, the count of model work
- :mod:`.geometry`   the mesh data model (`GTexMesh`), its builder from arrays, the rules of shared texels
- :mod:`.gltf`       the user's glTF document: read as it is, written back, re-indexed to a new layout
- :mod:`.loading`    mesh files into the data model (`load_mesh`): textures, scenes, OBJ objects, companion files
- :mod:`.render`     cameras, the exact rasterizer, R (views, depth hints, normals) and R^-1 (texels, merge, bake)
- :mod:`.uv`         UV checks, xatlas with cache, the keep-or-unwrap policy, partial layouts, per-object textures, fill
- :mod:`.diffusion`  Algorithm 1 and noise schedules, dynamic alignment, cross-view consistency, view prompts
- :mod:`.refine`     the inpainting and img2img epochs, canvases, view batches, colour, edits, each stage
- :mod:`.export`     the export route (write back, re-index then write back, rebuild) and never-overwriting files
- :mod:`.evaluation` measures, the oracle pipeline, ablations and reports
"""

from pathlib import Path

LOGGER_NAME = "genesistex"
#: Files shipped in the package beside the code: the demo mesh (``spot.obj``, CC0; see its README). Not named
#: ``examples``: ComfyUI's template browser would take such a folder for the workflow templates.
ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"
DEMO_MESH = ASSETS_DIR / "spot.obj"
