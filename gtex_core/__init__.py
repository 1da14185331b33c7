"""Host-agnostic GenesisTex core: geometry engine and (later) the sampling math.

Pure torch (+ numpy, trimesh, xatlas); never imports ComfyUI. Modules, one concern each:

- :mod:`.mesh`     load, validate and normalise meshes (`GTexMesh`)
- :mod:`.uv`       keep-existing-UV rules, xatlas unwrap with cache, gutter fill
- :mod:`.cameras`  orbit cameras and the paper's camera sets (`Camera`, `CameraSet`)
- :mod:`.raster`   exact pure-torch rasterizer
- :mod:`.render`   R, R^-1, depth hints, normals, similarity, softmax merge
- :mod:`.export`   GLB / OBJ export that never overwrites and never escapes its folder
- :mod:`.sampling` Algorithm 1 (texture-space sampling) over any denoiser, k-diffusion form
- :mod:`.align`    dynamic alignment (Eq. 7-8) and its c(t) schedules
- :mod:`.consistency` cross-view attention / group-norm math (style consistency)
"""

LOGGER_NAME = "genesistex"
