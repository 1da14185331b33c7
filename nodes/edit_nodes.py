"""Local re-texturing: GTexMeshTexture (the file's own texture as IMAGE + its charts as MASK) and GTexEditMask (the
region to repaint, from a UV-space mask or one drawn on a rendered view, grown and feathered)."""

from __future__ import annotations

from ..gtex_core import render as grender
from ..gtex_core.refine import edit as gedit
from ._checks import NodeInputError, finite_values, require_uvs


class GTexMeshTexture:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh": ("GTEX_MESH", {"tooltip": "A textured mesh whose own UVs were kept (GTexUVUnwrap mode "
                                                  "'keep_if_valid')."}),
                "texture_size": ("INT", {"default": 0, "min": 0, "max": 8192, "step": 8,
                                         "tooltip": "Resample to this size; 0 = the file's own size (square "
                                                    "textures) or its longer side."}),
            },
        }

    RETURN_TYPES = ("IMAGE", "MASK")
    RETURN_NAMES = ("texture", "charts")
    OUTPUT_TOOLTIPS = ("The mesh's base-colour texture (1, T, T, 3) in its UVs (row 0 is v = 1): edit it with any "
                       "image node, or give it to the sampler with an edit_mask.",
                       "Texels (1, T, T) inside the mesh's UV charts.")
    FUNCTION = "texture"
    CATEGORY = "GenesisTex/edit"
    DESCRIPTION = "The mesh file's own texture as an IMAGE, for editing part of it."

    def texture(self, mesh, texture_size):
        require_uvs(mesh, "GTexMeshTexture", "reading its texture")
        if mesh.texture is None:
            raise NodeInputError(
                f"GTexMeshTexture: {mesh.source} has no texture of its own here (the file has no base-colour image, "
                "or GTexUVUnwrap replaced its UVs, which makes the file's texture meaningless: its report says "
                "why; mode 'keep_if_valid' keeps them wherever they can be baked into, 'xatlas' always replaces "
                "them)")
        finite_values("GTexMeshTexture", f"the texture of mesh ({mesh.source})", mesh.texture, "texels",
                      channels=True, fix="give GTexLoadMesh a mesh (or a core MESH) whose texture holds colours in "
                                         "[0, 1]")
        h, w = mesh.texture.shape[:2]
        size = int(texture_size) or max(h, w)
        tex = gedit.as_texture(_square(mesh.texture), size)
        charts = grender.texel_geometry(mesh, size).mask.float()
        return (tex[None], charts[None])


def _square(texture):
    """A non-square texture stretched to its longer side (UVs address [0, 1]² whatever the pixel aspect)."""
    import torch.nn.functional as F

    h, w = texture.shape[:2]
    if h == w:
        return texture
    side = max(h, w)
    return F.interpolate(texture.permute(2, 0, 1)[None].float(), size=(side, side), mode="bilinear",
                         align_corners=False)[0].permute(1, 2, 0)


NODE_EDIT_MASK = "GTexEditMask"


def _view_mask(view_mask, cameras, view_index: int):
    """The (H, W) mask drawn on view ``view_index`` of ``cameras``, refused (naming its shape and the views' size)
    unless it is one mask of finite values with the views' aspect ratio: a mask of another aspect ratio was not
    drawn on these views, and lifting it would mark another part of the surface."""
    node, h, w = NODE_EDIT_MASK, cameras.height, cameras.width
    if view_mask.ndim == 3 and view_mask.shape[0] != 1:
        raise NodeInputError(f"{node}: view_mask holds {view_mask.shape[0]} masks; give the one of view_index")
    m = view_mask[0] if view_mask.ndim == 3 else view_mask
    expected = (f"the cameras' views are {h}x{w} (H x W); give the mask drawn on view {view_index} of "
                "GTexRenderViews with these cameras (at that size, or scaled with the same aspect ratio)")
    if m.ndim != 2:
        raise NodeInputError(f"{node}: view_mask must be one mask of shape (1, {h}, {w}), got "
                             f"{tuple(view_mask.shape)}; {expected}")
    mh, mw = int(m.shape[0]), int(m.shape[1])
    if mh < 1 or mw < 1 or abs(mw - mh * w / h) > 1:
        raise NodeInputError(f"{node}: view_mask is {mh}x{mw} (H x W) but {expected}")
    finite_values(node, "view_mask", m, "pixels")
    return m


class GTexEditMask:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh": ("GTEX_MESH", {"tooltip": "The mesh being edited (with UVs)."}),
                "texture_size": ("INT", {"default": 1024, "min": 64, "max": 8192, "step": 8,
                                         "tooltip": "Size of the texture-space mask (the texture's size)."}),
                "grow": ("INT", {"default": 2, "min": 0, "max": 256,
                                 "tooltip": "Grow the region by this many texels (covers a stroke's edge)."}),
                "feather": ("FLOAT", {"default": 6.0, "min": 0.0, "max": 256.0, "step": 0.5,
                                      "tooltip": "Soft band outside the region, in texels: the new texture "
                                                 "blends into the kept one there (0 = a hard edge)."}),
            },
            "optional": {
                "uv_mask": ("MASK", {"tooltip": "A mask in the texture's UV space (1 = repaint), e.g. painted on "
                                                "GTexMeshTexture's image."}),
                "view_mask": ("MASK", {"tooltip": "A mask drawn on one rendered view (the core mask editor on a "
                                                  "GTexRenderViews image); lifted onto the surface that view "
                                                  "sees."}),
                "cameras": ("GTEX_CAMERAS", {"tooltip": "The cameras the view was rendered with (with view_mask)."}),
                "view_index": ("INT", {"default": 0, "min": 0, "max": 63,
                                       "tooltip": "Which view of the camera set the mask was drawn on."}),
            },
        }

    RETURN_TYPES = ("MASK",)
    RETURN_NAMES = ("edit_mask",)
    OUTPUT_TOOLTIPS = ("Texels (1, T, T) to repaint: 1 inside, soft in the feathered band, 0 elsewhere.",)
    FUNCTION = "make"
    CATEGORY = "GenesisTex/edit"
    DESCRIPTION = "The region of the texture to repaint, from a UV mask or a mask drawn on a view."

    def make(self, mesh, texture_size, grow, feather, uv_mask=None, view_mask=None, cameras=None, view_index=0):
        require_uvs(mesh, "GTexEditMask", "an edit mask")
        size = int(texture_size)
        if uv_mask is None and view_mask is None:
            raise NodeInputError("GTexEditMask: connect uv_mask (a mask in UV space) or view_mask (a mask drawn on "
                                 "a rendered view, with its cameras)")
        # every input checked before the first rasterization
        if uv_mask is not None:
            finite_values(NODE_EDIT_MASK, "uv_mask", uv_mask, "texels")
        m = None
        if view_mask is not None:
            if cameras is None:
                raise NodeInputError("GTexEditMask: view_mask needs the cameras the view was rendered with "
                                     "(connect the GTexCameraSet of the GTexRenderViews the mask was drawn on)")
            if not 0 <= view_index < len(cameras):
                raise NodeInputError(f"GTexEditMask: view_index {view_index} is outside the camera set "
                                     f"(0..{len(cameras) - 1})")
            m = _view_mask(view_mask, cameras, int(view_index))
        region = None
        if uv_mask is not None:
            try:
                region = gedit.as_texel_mask(uv_mask, size, "uv_mask")
            except gedit.EditError as exc:
                raise gedit.EditError(f"{NODE_EDIT_MASK}: {exc}") from None
        if m is not None:
            # the camera as it is: its projection depends on the aspect ratio only, which _view_mask checked
            lifted = gedit.lift_view_mask(mesh, cameras[int(view_index)], m, size)
            region = lifted if region is None else region.maximum(lifted)
        charts = grender.texel_geometry(mesh, size).mask
        if not bool((region * charts).max() > 0):
            raise NodeInputError("GTexEditMask: the mask covers no texel of the mesh (drawn off the mesh, on a part "
                                 "this view does not see, or outside the UV charts)")
        return (gedit.grow_and_feather(region, int(grow), float(feather), charts)[None],)
