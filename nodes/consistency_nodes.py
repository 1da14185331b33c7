"""GTexStyleConsistency: cross-view self-attention and group norm on a MODEL clone and a VAE copy (Sec. 3.3.2).

The patching itself is in :mod:`._style_patches`; this module is the node.
"""

from __future__ import annotations

from ..gtex_core import consistency as gcons
from ._style_patches import patch_model, patch_vae

_SCOPES = {"all views (paper)": "all", "reference + neighbours": "neighbours"}


class GTexStyleConsistency:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "model": ("MODEL", {"tooltip": "SD1.x / SD2.x / SDXL model; a patched clone is returned."}),
                "cross_view_attention": ("BOOLEAN", {"default": True, "tooltip": "Self-attention attends to the "
                                                                                 "keys/values of other views."}),
                "cross_view_group_norm": ("BOOLEAN", {"default": True, "tooltip": "Group norm statistics over all "
                                                                                  "views of a chunk."}),
                "attention_scope": (list(_SCOPES), {"tooltip": "All views (paper; memory grows with N) or the "
                                                               "reference view + nearest views (fixed cost)."}),
                "scope_views": ("INT", {"default": 4, "min": 2, "max": 64,
                                        "tooltip": "reference + neighbours: views each view attends to "
                                                   "(itself and view 0 included)."}),
                "vae_decoder": ("BOOLEAN", {"default": True, "tooltip": "Patch the VAE decoder (group norms and "
                                                                        "mid-block attention)."}),
                "vae_encoder": ("BOOLEAN", {"default": False, "tooltip": "Also patch the VAE encoder."}),
            },
            "optional": {
                "vae": ("VAE", {"tooltip": "VAE to patch; its copy decodes the views as one style."}),
            },
        }

    RETURN_TYPES = ("MODEL", "VAE")
    RETURN_NAMES = ("model", "vae")
    OUTPUT_TOOLTIPS = ("Patched clone of the model.", "Patched copy of the VAE (None when no VAE is connected).")
    FUNCTION = "patch"
    CATEGORY = "GenesisTex/sampling"
    DESCRIPTION = "Cross-view style consistency (paper Sec. 3.3.2) for the UNet and the VAE decoder."

    def patch(self, model, cross_view_attention, cross_view_group_norm, attention_scope, scope_views,
              vae_decoder, vae_encoder, vae=None):
        if attention_scope not in _SCOPES:
            raise gcons.ConsistencyError(f"attention_scope must be one of {list(_SCOPES)}, got '{attention_scope}'")
        m = patch_model(model, bool(cross_view_attention), bool(cross_view_group_norm), _SCOPES[attention_scope],
                        int(scope_views))
        v = None
        if vae is not None:
            v = patch_vae(vae, bool(vae_decoder), bool(vae_encoder)) if (vae_decoder or vae_encoder) else vae
        return (m, v)
