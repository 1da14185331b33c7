"""GTexTextureSpaceSampler: Algorithm 1 run as a ComfyUI sampler (KSAMPLER + sample_custom)."""

from __future__ import annotations

import torch

from ..gtex_core import render as grender
from ..gtex_core.diffusion import sampling as gs
from ..gtex_core.refine import edit as gedit
from ..gtex_core.refine import stages as gstages
from ..gtex_core.support import memory_estimate as gmem
from ..gtex_core.support import model_work as gwork
from . import _conditioning, _control, _diffusion, _host, _inputs, _latents, _model_checks, _patch_control, _schedules
from ._checks import NodeInputError, check_memory, finite_numbers, finite_values, require_uvs, single_texture
from ._style_patches import bounded_attention_vae

NODE = "GTexTextureSpaceSampler"


def _edit_inputs(texture, edit_mask, texture_size: int):
    """(original (T, T, 3), edit mask (T, T)) at the output's size, or None; both inputs or neither."""
    if texture is None and edit_mask is None:
        return None
    if texture is None or edit_mask is None:
        given, missing = ("texture", "edit_mask") if edit_mask is None else ("edit_mask", "texture")
        raise NodeInputError(f"{NODE}: {given} is connected but {missing} is not; a local edit needs both (the "
                             "existing texture, e.g. GTexMeshTexture's, and the mask of what to repaint)")
    original = gedit.as_texture(single_texture(texture, node=NODE), texture_size, f"{NODE}: texture")
    finite_values(NODE, "edit_mask", edit_mask, "texels")
    mask = gedit.as_texel_mask(edit_mask, texture_size, f"{NODE}: edit_mask")
    if not bool((mask > 0).any()):
        raise NodeInputError(f"{NODE}: edit_mask is 0 everywhere, so nothing would be repainted; draw the region "
                             "to repaint (1 = repaint) or disconnect texture and edit_mask")
    return original, mask


def default_latent_texture_size(cameras) -> int:
    """4x the latent width: measured round-trip R(R^-1) PSNR rises up to about there (see the README)."""
    return 4 * (max(cameras.width, cameras.height) // 8)


class GTexTextureSpaceSampler:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "model": _inputs.MODEL,
                "positive": _inputs.POSITIVE,
                "negative": _inputs.NEGATIVE,
                "vae": _inputs.described(_inputs.VAE, "Decodes the N views as one batch."),
                "mesh": _inputs.described(_inputs.MESH, "Mesh with UVs (GTexUVUnwrap)."),
                "cameras": _inputs.described(_inputs.CAMERAS, "Sampling views (paper: 4 at elevation 0)."),
                "schedule": ("GTEX_ALIGN_SCHEDULE", {"tooltip": "Dynamic alignment c(t) (GTexDynamicAlignSchedule)."}),
                "seed": _inputs.described(_inputs.SEED, "Seed of all noise of the run."),
                "steps": _inputs.described(_inputs.STEPS, "DDIM steps on a linear time schedule (paper: 20)."),
                "cfg": _inputs.CFG,
                "eta": ("FLOAT", {"default": 1.0, "min": 0.0, "max": 1.0, "step": 0.01,
                                  "tooltip": "DDIM eta (paper: 1)."}),
                "control_strength": _inputs.CONTROL_STRENGTH,
                "control_start": ("FLOAT", {"default": 0.0, "min": 0.0, "max": 1.0, "step": 0.001,
                                            "tooltip": "Fraction of the steps where control starts."}),
                "control_end": ("FLOAT", {"default": 1.0, "min": 0.0, "max": 1.0, "step": 0.001,
                                          "tooltip": "Fraction of the steps where control ends."}),
                "control_uncond": _inputs.CONTROL_UNCOND,
                "view_size": ("INT", {"default": 0, "min": 0, "max": 4096, "step": 8,
                                      "tooltip": "View resolution; 0 = the camera set's size (512 for SD1.5, "
                                                 "1024 for SDXL)."}),
                "latent_texture_size": ("INT", {"default": 0, "min": 0, "max": 4096, "step": 8,
                                                "tooltip": "Size of the N latent textures; 0 = 4x the latent "
                                                           "width (256 for 512 views)."}),
                "texture_size": ("INT", {"default": 1024, "min": 64, "max": 8192, "step": 64,
                                         "tooltip": "Size of the output texture."}),
                "merge_temperature": ("FLOAT", {"default": grender.BAKE_TEMPERATURE, "min": 0.01, "max": 10.0,
                                                "step": 0.01,
                                                "tooltip": "Softmax temperature of the bake's similarity merge. "
                                                           "Low (0.05): each texel comes from the view that saw it "
                                                           "most directly, blended where two views tie (sharp); "
                                                           "the paper's 1 is nearly an average of the views "
                                                           "(blurry where they disagree)."}),
                "align_temperature": ("FLOAT", {"default": grender.ALIGN_TEMPERATURE, "min": 0.01, "max": 10.0,
                                                "step": 0.01,
                                                "tooltip": "Softmax temperature of the latent texture the "
                                                           "dynamic alignment pulls the views towards (z_unitex, "
                                                           "Eq. 7)."}),
            },
            "optional": {
                "control_net": _inputs.described(_inputs.CONTROL_NET, "Depth ControlNet; hints come from the mesh, "
                                                                             "one per view in camera order."),
                "texture": _inputs.described(_inputs.TEXTURE, "Existing texture (1, T, T, 3) in the mesh's UVs "
                                                              "(GTexMeshTexture): with edit_mask, only the masked "
                                                              "region is repainted and the rest is kept."),
                "edit_mask": ("MASK", {"tooltip": "Texels (1, T, T) to repaint (1) in the texture; 0 keeps the "
                                                  "existing texture exactly, soft values blend "
                                                  "(GTexEditMask grows/feathers a mask or lifts one drawn on "
                                                  "a view)."}),
            },
        }

    RETURN_TYPES = ("IMAGE", "MASK", "IMAGE", "IMAGE", "STRING")
    RETURN_NAMES = ("texture", "coverage", "views", "depth_hints", "info")
    OUTPUT_TOOLTIPS = ("Sampled texture (1, T, T, 3) in the mesh's UVs; texels no view saw have the colour of the "
                       "painted surface near them.", "Texels seen by any view.",
                       "The N decoded views.", "The depth hints given to the ControlNet, in view order.",
                       "The model's work (calls, latent pixels).")
    FUNCTION = "sample"
    CATEGORY = "GenesisTex/sampling"
    DESCRIPTION = "GenesisTex texture-space sampling (paper Alg. 1) with dynamic alignment."

    def sample(self, model, positive, negative, vae, mesh, cameras, schedule, seed, steps, cfg, eta,
               control_strength, control_start, control_end, control_uncond, view_size, latent_texture_size,
               texture_size, merge_temperature, align_temperature=grender.ALIGN_TEMPERATURE, control_net=None,
               texture=None, edit_mask=None):
        # --- validate everything before any long work
        finite_numbers(NODE, cfg=cfg, eta=eta, control_strength=control_strength, control_start=control_start,
                       control_end=control_end, merge_temperature=merge_temperature,
                       align_temperature=align_temperature)
        for name, value in (("merge_temperature", merge_temperature), ("align_temperature", align_temperature)):
            if not value > 0:
                raise gs.SamplingError(f"{NODE}: {name} must be positive, got {value}")
        if steps < 1:
            raise gs.SamplingError(f"{NODE}: steps must be >= 1, got {steps}")
        _model_checks.diffusion_model_of(model, NODE)
        _model_checks.check_vae(model, vae, NODE)
        channels = _model_checks.latent_channels(model)
        vae = bounded_attention_vae(vae)
        if control_net is not None:
            _model_checks.check_control_net(model, control_net, NODE)
        if not 0.0 <= control_start <= control_end <= 1.0:
            raise gs.SamplingError(f"{NODE}: need 0 <= control_start <= control_end <= 1, got {control_start}, "
                                   f"{control_end}")
        if view_size:
            cameras = cameras.resized(view_size, view_size)
        if cameras.width % 8 or cameras.height % 8:
            raise gs.SamplingError(f"{NODE}: view size {cameras.width}x{cameras.height} must be a multiple of 8")
        require_uvs(mesh, NODE, "texture-space sampling")
        edit = _edit_inputs(texture, edit_mask, int(texture_size))
        # one prompt for all views, or one per camera (GTexViewPrompts), in camera order
        positive = _conditioning.for_views(positive, cameras, NODE, "positive")
        negative = _conditioning.for_views(negative, cameras, NODE, "negative")
        c_weights = schedule.weights(int(steps))
        noise_schedule = _schedules.noise_schedule(model, NODE)
        schedule_sigmas = noise_schedule.linear_time(int(steps))
        lt_size = int(latent_texture_size) or default_latent_texture_size(cameras)
        _latents.check_decode_fits(vae, (len(cameras), channels, cameras.height // 8, cameras.width // 8), NODE)
        side = max(cameras.width, cameras.height)

        def need(view_size=side, latent_texture_size=int(latent_texture_size), texture_size=int(texture_size)):
            lt = latent_texture_size or 4 * (view_size // 8)  # 0 follows the view size, as below
            return gmem.sampler_bytes(len(cameras), view_size, lt, texture_size)

        check_memory(NODE, f"sampling {len(cameras)} views of {cameras.width}x{cameras.height} over "
                           f"{lt_size}² latent textures into a {int(texture_size)}² texture", need,
                     (gmem.Setting("view_size", side, 64), gmem.Setting("texture_size", int(texture_size), 64, 64),
                      gmem.Setting("latent_texture_size", lt_size, 64)))

        # --- per-mesh / per-camera geometry, once
        _host.check_interrupted()
        full_views = grender.render_geometry(mesh, cameras)  # once: hints, latent visibility and the bake
        if not any(bool(v.mask.any()) for v in full_views):
            raise gs.SamplingError(
                f"{NODE}: {mesh.source} is outside every camera view (nothing to texture); check the camera "
                "distance/fov."
            )
        views = gs.build_latent_views(mesh, cameras, lt_size, float(align_temperature), full_views=full_views)
        h, w = cameras.height // 8, cameras.width // 8
        if not bool(views.covered.any()):
            # the full-size views see the mesh (checked above), so the latents are what is too small: a texel
            # counts only where its whole bilinear footprint in the latent lies on the mesh
            raise gs.SamplingError(
                f"{NODE}: at {cameras.width}x{cameras.height} views the latents are {w}x{h} pixels, too few to "
                f"lie wholly on {mesh.source} for texture-space sampling (no texel is usable); set view_size to 128 "
                "or more (the paper: 512), or move the cameras closer so the mesh fills more of each view."
            )
        hints = torch.stack([grender.depth_hint(v) for v in full_views])[..., None].expand(-1, -1, -1, 3)
        hints = hints.contiguous()
        n = len(cameras)

        # --- conditioning: one depth hint per view, in view order (the host repeats them per cond/uncond chunk)
        model = _patch_control.with_view_control_images(model, vae, hints)  # Qwen-Image's model-patch control
        if _model_checks.reads_control_image(model):  # FLUX.1-Depth: each view's depth latent beside its own
            positive, negative = _control.with_control_image((positive, negative), vae, hints)
        if control_net is not None:
            hint = hints.movedim(-1, 1)
            positive, negative = _control.control_inputs((positive, negative), control_net, hint, control_strength,
                                                        control_start, control_end, bool(control_uncond), vae)

        sigmas = schedule_sigmas.float()
        noise = gs.SamplerNoise.generate((n, channels, h, w), int(steps), int(seed))
        known = None
        if edit is not None:  # the kept texture as every view shows it, encoded: sampling is tied to it there
            original, emask = edit
            pixels = gedit.known_views(full_views, original)
            latents = _latents.encode_images(vae, pixels)[:, :channels].float().cpu()
            known = gs.KnownContent(latents, gedit.view_keep_weights(full_views, emask))
        work = gwork.ModelWork()
        samples = self._run(_diffusion.counting_work(model, work), positive, negative, cfg, sigmas, views, noise,
                            c_weights, eta, seed, n, h, w, known, flow=noise_schedule.flow)

        decoded = _latents.decode_views(vae, samples)
        if decoded.shape[:3] != (n, cameras.height, cameras.width):
            raise _model_checks.ModelCompatibilityError(
                f"{NODE}: the VAE decoded latents of {w}x{h} to {tuple(decoded.shape)}; expected "
                f"({n}, {cameras.height}, {cameras.width}, 3). Use the VAE that matches the model."
            )
        # texels no view saw take the colour of the painted surface near them (not black; coverage still says
        # which were painted, so inpainting repaints them); kept texels of an edit exactly as they were
        texture, coverage = gstages.bake_sampled_views(
            mesh, cameras, decoded[..., :3].float(), int(texture_size), float(merge_temperature), views=full_views,
            edit=None if edit is None else gstages.Edit(edit[0], edit[1]))
        info = f"sampled {n} views of {cameras.width}x{cameras.height}, {int(steps)} steps\n{work.describe()}"
        return (texture[None].clamp(0, 1), coverage[None].float(), decoded, hints, info)

    @staticmethod
    def _run(model, positive, negative, cfg, sigmas, views, noise, c_weights, eta, seed, n, h, w, known=None,
             flow=False):
        import comfy.sample
        import comfy.samplers
        import latent_preview

        # Algorithm 1 runs on (N, C, h, w); a model with a time axis (Qwen-Image) is given (N, C, 1, h, w)
        def to_model(t):
            return _latents.to_model_latents(model, t)

        def sampler_function(model_k, x, sigmas_dev, extra_args=None, callback=None, disable=None):
            extra_args = extra_args or {}
            lv = views.to(x.device, x.dtype)
            nz = noise.to(x.device, x.dtype)
            kn = None
            if known is not None:  # the VAE's latents in the model's space (the host's latent format)
                latents = model.model.process_latent_in(to_model(known.latents.to(x.device, x.dtype)))
                kn = gs.KnownContent(_latents.from_model_latents(latents), known.keep.to(x.device, x.dtype))
            s_in = x.new_ones([x.shape[0]])

            def denoise(xx, sigma):
                return _latents.from_model_latents(model_k(to_model(xx), sigma * s_in, **extra_args))

            def step_callback(k, xx, x0, sigma):
                if callback is not None:
                    callback({"x": to_model(xx), "i": k, "sigma": sigma, "sigma_hat": sigma,
                              "denoised": to_model(x0)})

            return to_model(gs.texture_space_sampling(denoise, sigmas_dev, lv, nz, c_weights, float(eta),
                                                      step_callback, _host.check_interrupted, known=kn, flow=flow))

        sampler = comfy.samplers.KSAMPLER(sampler_function)
        latent = to_model(torch.zeros((n, noise.background.shape[1], h, w)))
        callback = latent_preview.prepare_callback(model, int(sigmas.shape[0]) - 1)
        return comfy.sample.sample_custom(model, torch.zeros_like(latent), float(cfg), sampler, sigmas, positive,
                                          negative, latent, callback=callback, disable_pbar=True, seed=int(seed))
