"""Host-agnostic GenesisTex core: the geometry engine, the sampling math and the evaluation.

Pure torch (+ numpy, trimesh, xatlas, kornia); never imports ComfyUI or the headless layer. Modules, one concern
each:

- :mod:`.errors`   the one base error (`GTexError`) every module's errors derive from
- :mod:`.mesh`     the mesh data model, validated and normalised (`GTexMesh`, `require_uvs`); re-exports `load_mesh`
- :mod:`.mesh_instances` the rules of scene instances that share texels
- :mod:`.mesh_loading` loading mesh files (`load_mesh`): format checks, trimesh, repairs, the loader's notes
- :mod:`.mesh_textures` a file's base-colour textures: found, bounded in size, shared across parts
- :mod:`.scene_flatten` a glTF node tree or an OBJ's objects and groups as world-space parts and scene nodes
- :mod:`.obj_objects`, :mod:`.mesh_files` an OBJ's objects and groups; the files a mesh names
- :mod:`.uv`       keep-existing-UV rules, xatlas unwrap with cache, chart mask, gutter fill
- :mod:`.uv_partial` partial UVs: the file's layout kept, the parts without UVs charted into its free space
- :mod:`.cameras`  orbit cameras and the paper's camera sets (`Camera`, `CameraSet`, `resized`)
- :mod:`.grid`     UV -> pixel -> grid_sample conversions and window filters (one convention)
- :mod:`.raster`   exact pure-torch rasterizer
- :mod:`.render`   R, R^-1, depth hints, normals, similarity, softmax merge, bake
- :mod:`.sampling` Algorithm 1 (texture-space sampling) over any denoiser, k-diffusion form; noise schedules
- :mod:`.align`    dynamic alignment (Eq. 7-8) and its c(t) schedules
- :mod:`.consistency` cross-view attention / group-norm math (style consistency)
- :mod:`.refine`   the inpainting and img2img epochs (Sec. 3.4) over a paint callback (`PaintRequest`)
- :mod:`.color`    histogram matching (RGB, Lab)
- :mod:`.export`   GLB / OBJ export that never overwrites and never escapes its folder
- :mod:`.evaluation` measures (coverage, seams, view disagreement, PSNR/SSIM, FID/KID), the oracle pipeline,
  ablations and reports
"""

from pathlib import Path

LOGGER_NAME = "genesistex"
#: Files shipped in the package beside the code: the demo mesh (``spot.obj``, CC0; see its README). Not named
#: ``examples``: ComfyUI's template browser would take such a folder for the workflow templates.
ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"
DEMO_MESH = ASSETS_DIR / "spot.obj"
