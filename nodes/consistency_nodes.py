"""GTexStyleConsistency: cross-view self-attention and group norm on a MODEL clone and a VAE copy (Sec. 3.3.2).

The patching itself is in :mod:`._style_patches`; this module is the node.
"""

from __future__ import annotations

from ._choices import Choices
from ._style_patches import patch_model, patch_vae

NODE = "GTexStyleConsistency"
#: attention_scope value -> the core's scope (gtex_core.diffusion.consistency.SCOPES)
_SCOPES = {"all_views": "all", "reference_neighbours": "neighbours"}
SCOPES = Choices(
    values=tuple(_SCOPES),
    legacy={"all views (paper)": "all_views", "reference + neighbours": "reference_neighbours"},
    help={"all_views": "every view attends to all views of its chunk (the paper; memory grows with N)",
          "reference_neighbours": "each view attends to the reference view 0 and its nearest views, scope_views "
                                  "in all (a fixed cost)"},
)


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
                "attention_scope": SCOPES.input("all_views", "Which views each view's self-attention attends to."),
                "scope_views": ("INT", {"default": 4, "min": 2, "max": 64,
                                        "tooltip": "reference_neighbours: views each view attends to "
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

    @classmethod
    def VALIDATE_INPUTS(cls, attention_scope):
        return SCOPES.validate(attention_scope, "attention_scope")  # labels of earlier versions load too

    def patch(self, model, cross_view_attention, cross_view_group_norm, attention_scope, scope_views,
              vae_decoder, vae_encoder, vae=None):
        scope = _SCOPES[SCOPES.resolve(attention_scope, NODE, "attention_scope")]
        m = patch_model(model, bool(cross_view_attention), bool(cross_view_group_norm), scope, int(scope_views))
        v = None
        if vae is not None:
            v = patch_vae(vae, bool(vae_decoder), bool(vae_encoder)) if (vae_decoder or vae_encoder) else vae
        return (m, v)
