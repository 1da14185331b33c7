"""The workflows shipped in ``workflows/``, defined in code (``scripts/make_workflows.py`` writes the files).

- ``genesistex_paper_sd15``: the paper's full pipeline, SD1.5 + depth ControlNet v1.1, paper settings.
- ``genesistex_paper_sdxl``: the same with an SDXL checkpoint and an SDXL depth ControlNet at 1024² views.
- ``genesistex_fast_preview``: texture-space sampling only (no refinement), for quick looks.
- ``genesistex_fewstep_sd15``: the full pipeline for few-step models (LCM, Turbo, Hyper-SD, DMD2): 6 sampling steps,
  low CFG, core ModelSamplingDiscrete in front of every stage.
- ``genesistex_retexture_region``: local re-texturing of a textured mesh: a region drawn on a view is repainted
  by every stage, the rest of the file's own texture is kept.
- ``genesistex_pbr_sd15``: the paper pipeline, then a material: views of the painted mesh decomposed by Marigold's
  IID appearance model (Material Estimate) and its normals model (Normal Estimate), albedo / metallic-roughness /
  normals baked back (Bake Views) and exported as base colour (the light taken out), metallic-roughness and a
  tangent-space normal map.
"""

from __future__ import annotations

from dataclasses import dataclass

from .builder import GraphBuilder
from .conversion import NodeSpec

#: The demo mesh name the workflows load (``input/3d/spot.obj``); `run --mesh` and the Load Mesh node change it.
DEFAULT_MESH = "3d/spot.obj"
DEFAULT_PROMPT = "a cow with black and white patches, pink nose, photorealistic, highly detailed"
DEFAULT_NEGATIVE = "blurry, low quality, strong shadows, text, watermark"
SD15_CHECKPOINT = "v1-5-pruned-emaonly-fp16.safetensors"  # the name ComfyUI's own default graph loads
SD15_DEPTH_CONTROLNET = "control_v11f1p_sd15_depth_fp16.safetensors"
#: The Marigold IID pipeline folder the PBR workflow's Material Estimate names (models/marigold/<this>).
MARIGOLD_APPEARANCE = "marigold-iid-appearance-v1-1"
#: The Marigold normals pipeline folder its Normal Estimate names.
MARIGOLD_NORMALS = "marigold-normals-v1-1"
#: Where the frontend's missing-models dialog may download the workflows' public model files from
#: (``properties.models`` of a loader node: name, url, directory). Its rules: huggingface.co or civitai.com,
#: ``.safetensors``/``.sft`` only; the name must equal the loader's value.
MODEL_SOURCES = {
    SD15_CHECKPOINT: ("checkpoints", "https://huggingface.co/Comfy-Org/stable-diffusion-v1-5-archive/resolve/main/"
                                     "v1-5-pruned-emaonly-fp16.safetensors"),
    SD15_DEPTH_CONTROLNET: ("controlnet", "https://huggingface.co/comfyanonymous/ControlNet-v1-1_fp16_safetensors/"
                                          "resolve/main/control_v11f1p_sd15_depth_fp16.safetensors"),
    "sd_xl_base_1.0.safetensors": ("checkpoints", "https://huggingface.co/stabilityai/stable-diffusion-xl-base-1.0/"
                                                  "resolve/main/sd_xl_base_1.0.safetensors"),
    "diffusers_xl_depth_full.safetensors": ("controlnet", "https://huggingface.co/lllyasviel/sd_control_collection/"
                                                          "resolve/main/diffusers_xl_depth_full.safetensors"),
}
#: (class, input) COMBOs listing the machine's files: their values are names the user must have.
MACHINE_LISTS = (("CheckpointLoaderSimple", "ckpt_name"), ("ControlNetLoader", "control_net_name"),
                 ("GTexLoadMesh", "mesh_file"), ("GTexMaterialEstimate", "model"),
                 ("GTexNormalEstimate", "model"))


@dataclass(frozen=True)
class Variant:
    name: str
    title: str
    checkpoint: str
    controlnet: str
    view_size: int
    texture_size: int
    arch: str  # tiny-model architecture the tests and the demo swap in
    refine: bool
    style_consistency: bool
    steps: int
    note: str
    sampling: str | None = None  # core ModelSamplingDiscrete in front of the model ("lcm", "eps", ...), or none
    cfg: float | None = None  # sampler and refiners; None keeps the nodes' defaults (paper: 7.5)
    refine_steps: int | None = None  # inpainting and img2img steps; None keeps the nodes' defaults
    edit: bool = False  # re-texture a region of the mesh's own texture (the rest is kept)
    mesh: str = DEFAULT_MESH
    pbr: bool = False  # then a material: Material Estimate, Bake Views, Export GLB's maps


@dataclass(frozen=True)
class Refinement:
    """The refiners' settings in the shipped workflows (measured in ``benchmarks/bench_model_work.py``).

    ``min_blank_percent``: Reference Inpaint skips views whose blank area is smaller (a share of the view's
    foreground); ``img2img_steps``: the paper's 20-step DDIM schedule at strength 0.35 visits 7 timesteps
    (349, 299, ..., 49), which is what 7 steps inside the strength give on the nodes' trailing schedule;
    ``canvas``: the inpainting canvas: the part of each view around its blank area at the view's resolution
    (the compact canvas, the view's own area, where that part is not smaller); ``crop_views``: img2img repaints
    the part of each view around the object, not the background."""

    min_blank_percent: float = 1.0
    img2img_steps: int = 7
    canvas: str = "region"
    crop_views: bool = True
    batch_overlap: float = 0.1  # views sharing up to 10 % of their texels share a model call

    def oracle_settings(self) -> dict:
        """The same settings as :class:`gtex_core.evaluation.oracle.PipelineConfig` fields."""
        return {"inpaint_min_blank": self.min_blank_percent / 100.0, "img2img_steps": self.img2img_steps,
                "inpaint_layout": self.canvas, "img2img_crop": self.crop_views, "batch_overlap": self.batch_overlap}


#: What the shipped workflows' refiners use.
REFINEMENT = Refinement()


_SD15_NOTE = """GenesisTex: the paper's full pipeline (SD1.5)

Models (pick yours in the two loaders; when a file is missing, ComfyUI offers to download the named one):
- Load Checkpoint: any Stable Diffusion 1.5 checkpoint in models/checkpoints (e.g. v1-5-pruned-emaonly-fp16.safetensors, the one ComfyUI's default graph uses).
- Load ControlNet Model: the depth ControlNet v1.1 for SD1.5 in models/controlnet (control_v11f1p_sd15_depth_fp16.safetensors, or the .pth original). It must match the checkpoint's family; the sampler refuses a mismatch before it starts.

Mesh: put an OBJ/GLB/PLY/STL in ComfyUI's input/3d folder (or upload it on GenesisTex Load Mesh) and pick it.

Stages: 1 sampling in texture space over 4 views (20 DDIM steps, CFG 7.5, dynamic alignment, cross-view style consistency on the UNet and the VAE), 2 reference-based inpainting over 13 views, 3 img2img refinement over 8 views with histogram matching, 4 export: the GLB (output/GenesisTex/) opens in Preview 3D.
Change the prompt in the two text boxes; seeds on the sampler and refiners. The positive prompt is per view: each camera adds the phrase of the side it sees (front / side / back / top / bottom), so the back is not asked for a face; edit or empty the phrases there."""

_SDXL_NOTE = """GenesisTex: the paper's pipeline on SDXL (1024 x 1024 views, 2048 texture)

Models:
- Load Checkpoint: an SDXL base checkpoint in models/checkpoints (e.g. sd_xl_base_1.0.safetensors).
- Load ControlNet Model: an SDXL depth ControlNet in models/controlnet (e.g. diffusers_xl_depth_full.safetensors). SD1.5 ControlNets do not fit SDXL; the sampler says so before it starts.

Needs much more memory and time than the SD1.5 workflow (13 inpainting and 8 img2img views at 1024).
Mesh: input/3d (or upload on GenesisTex Load Mesh). Output: output/GenesisTex/ (GLB + texture PNG)."""

_FAST_NOTE = """GenesisTex: fast preview (texture-space sampling only)

Models: an SD1.5 checkpoint and the SD1.5 depth ControlNet v1.1 (control_v11f1p_sd15_depth_fp16.safetensors), as in the full workflow. Only the 4 sampling views are painted (12 steps, no style consistency, no inpainting or refinement), so areas none of the 4 views sees take the colours of the painted surface around them: use it to try prompts and seeds, then run the full workflow."""

_FEWSTEP_NOTE = """GenesisTex for few-step models (LCM, SD-Turbo, Hyper-SD, DMD2): the full pipeline in 6 + 4 + 4 steps

Models:
- Load Checkpoint: an SD1.5 few-step checkpoint in models/checkpoints (an LCM-merged one such as dreamshaper_8LCM.safetensors), or your SD1.5 checkpoint with an LCM-LoRA: add a Load LoRA after Load Checkpoint (CLI: --lora lcm-lora-sdv1-5.safetensors).
- ModelSamplingDiscrete: "lcm" for LCM checkpoints and LCM-LoRAs; "eps" for Turbo, Hyper-SD and DMD2 models. Every stage samples on the schedule it sets (the sampler reads the patched model).
- Load ControlNet Model: control_v11f1p_sd15_depth_fp16.safetensors, as in the paper workflow.

CFG 1.5 (few-step models are distilled for little or no guidance). Stages as in the paper workflow; output in output/GenesisTex/."""

_EDIT_NOTE = """GenesisTex: re-texture a region of a textured mesh (the rest of its texture is kept)

Mesh: a textured OBJ/GLB in input/3d whose own UVs can be kept (UV unwrap mode "keep_if_valid"); Mesh texture reads its texture. Models: as in the paper workflow (SD1.5 + depth ControlNet v1.1).

The region: "Stroke on view 1" is a rectangle drawn on sampling view 1 (the second image of "Your texture, sampling views 0-3"; view_index on Edit mask says which view). To draw your own: save that view, load it in a Load Image node, paint the region in its mask editor, and connect Load Image's MASK to Edit mask's view_mask instead (or give a mask in the texture's UV space to uv_mask). Edit mask grows the region and feathers its edge; only texels inside it change.

The prompt says what the region becomes. Every stage (sampling, inpainting, img2img) repaints only the region; texels outside it are the file's own, bit for bit. Output: output/GenesisTex/ (GLB + texture PNG)."""

_FLUX_NOTE = """GenesisTex on FLUX.1 (flow matching; needs ComfyUI v0.3.64 or newer)

Models:
- Load Checkpoint: a FLUX.1 checkpoint that holds its text encoders and VAE, in models/checkpoints (e.g. flux1-dev-fp8.safetensors; for flux1-schnell-fp8.safetensors set 4 steps). FLUX dev is guidance-distilled: CFG stays 1.0 (the negative prompt is then not used) and the model runs at its default guidance 3.5 (core FluxGuidance after the prompt changes it).
- Load ControlNet Model: a FLUX depth or union ControlNet that core Load ControlNet Model reads (the InstantX / Shakker-Labs layout, e.g. FLUX.1-dev-ControlNet-Union-Pro-2.0.safetensors), in models/controlnet. An SD1.5/SDXL ControlNet is refused before anything runs.

Stages: 1 sampling in texture space over 4 views of 1024 x 1024 (20 steps of the flow form of the paper's DDIM step on the model's own shifted schedule, dynamic alignment, cross-view joint attention on the transformer and the VAE), 2 reference inpainting over 13 views, 3 img2img over 8 views with histogram matching, 4 export (output/GenesisTex/)."""

_SD35_NOTE = """GenesisTex on SD3.5 Large (flow matching; needs ComfyUI v0.3.64 or newer)

Models:
- Load Checkpoint: an SD3.5 checkpoint that holds its text encoders, in models/checkpoints (e.g. sd3.5_large_fp8_scaled.safetensors). SD3.5 Medium runs too with a depth ControlNet made for it.
- Load ControlNet Model: the SD3.5 Large depth ControlNet (sd3.5_large_controlnet_depth.safetensors) in models/controlnet. An SD1.5/SDXL ControlNet is refused before anything runs.

Stages: 1 sampling in texture space over 4 views of 1024 x 1024 (20 steps, CFG 4.5, the flow form of the paper's DDIM step on the model's shift-3 schedule, dynamic alignment, cross-view joint attention on the transformer and the VAE), 2 reference inpainting over 13 views, 3 img2img over 8 views with histogram matching, 4 export (output/GenesisTex/)."""

_PBR_NOTE = """GenesisTex: a PBR material (SD1.5 paper pipeline, then albedo without the light, roughness, metallic, normals)

Models:
- Load Checkpoint / Load ControlNet Model: as in the paper workflow (an SD1.5 checkpoint; control_v11f1p_sd15_depth_fp16.safetensors).
- Material Estimate: Marigold's IID appearance model as a folder in models/marigold: download the whole folder of prs-eth/marigold-iid-appearance-v1-1 from Hugging Face (model_index.json, unet/, vae/, text_encoder/, tokenizer/, scheduler/) into models/marigold/marigold-iid-appearance-v1-1.
- Normal Estimate: Marigold's normals model the same way: prs-eth/marigold-normals-v1-1 into models/marigold/marigold-normals-v1-1.
Both need the diffusers package (pip install "diffusers>=0.43" in ComfyUI's Python).

Stages 1-3 paint the texture as the paper does. 4 Material: the painted mesh is rendered from the 8 img2img cameras; Material Estimate takes the light out of each view (albedo) and predicts roughness and metallic, Normal Estimate predicts each view's surface normals (the detail the painting suggests); Bake Views merges each back into the texture (the normals against the mesh's own, as a tangent-space normal map). 5 Export: the GLB's base colour is the albedo, with metallic-roughness and normal maps (output/GenesisTex/); the lit texture is saved beside it."""

#: The tiny-model architectures of flow-matching transformers (the tests skip their runs on hosts without them).
FLOW_ARCHS = ("flux", "sd3")

VARIANTS = {
    "genesistex_paper_sd15": Variant("genesistex_paper_sd15", "GenesisTex paper pipeline (SD1.5)",
                                     SD15_CHECKPOINT, SD15_DEPTH_CONTROLNET, 512, 1024,
                                     "sd15_lite", True, True, 20, _SD15_NOTE),
    "genesistex_paper_sdxl": Variant("genesistex_paper_sdxl", "GenesisTex paper pipeline (SDXL)",
                                     "sd_xl_base_1.0.safetensors", "diffusers_xl_depth_full.safetensors", 1024, 2048,
                                     "sdxl_lite", True, True, 20, _SDXL_NOTE),
    "genesistex_fast_preview": Variant("genesistex_fast_preview", "GenesisTex fast preview (SD1.5, sampling only)",
                                       SD15_CHECKPOINT, SD15_DEPTH_CONTROLNET, 512, 1024,
                                       "sd15_lite", False, False, 12, _FAST_NOTE),
    "genesistex_fewstep_sd15": Variant("genesistex_fewstep_sd15", "GenesisTex for few-step models (SD1.5 LCM/Turbo)",
                                       "dreamshaper_8LCM.safetensors", SD15_DEPTH_CONTROLNET, 512, 1024,
                                       "sd15_lite", True, True, 6, _FEWSTEP_NOTE, sampling="lcm", cfg=1.5,
                                       refine_steps=4),
    "genesistex_retexture_region": Variant("genesistex_retexture_region",
                                           "GenesisTex re-texture a region (SD1.5, the rest kept)",
                                           SD15_CHECKPOINT, SD15_DEPTH_CONTROLNET, 512, 1024, "sd15_lite", True,
                                           True, 20, _EDIT_NOTE, edit=True, mesh="3d/fuze.obj"),
    "genesistex_pbr_sd15": Variant("genesistex_pbr_sd15", "GenesisTex PBR material (SD1.5 + Marigold)",
                                   SD15_CHECKPOINT, SD15_DEPTH_CONTROLNET, 512, 1024, "sd15_lite", True, True, 20,
                                   _PBR_NOTE, pbr=True),
    "genesistex_flux": Variant("genesistex_flux", "GenesisTex on FLUX.1 (flow matching)", "flux1-dev-fp8.safetensors",
                               "FLUX.1-dev-ControlNet-Union-Pro-2.0.safetensors", 1024, 2048, "flux", True, True, 20,
                               _FLUX_NOTE, cfg=1.0),
    "genesistex_sd35": Variant("genesistex_sd35", "GenesisTex on SD3.5 Large (flow matching)",
                               "sd3.5_large_fp8_scaled.safetensors", "sd3.5_large_controlnet_depth.safetensors", 1024,
                               2048, "sd3", True, True, 20, _SD35_NOTE, cfg=4.5),
}

EDIT_PROMPT = "a label with bright blue and white stripes"
#: The re-texture workflow's default region: a rectangle on sampling view EDIT_VIEW (fuze.obj's label side), as
#: (x, y, width, height) fractions of the view.
EDIT_VIEW = 1
EDIT_STROKE = (11 / 32, 3 / 8, 5 / 16, 1 / 4)


def edit_stroke_pixels(side: int) -> tuple[int, int, int, int]:
    return tuple(int(round(f * side)) for f in EDIT_STROKE)  # type: ignore[return-value]

GROUP_GAP = 90
_COLORS = {"models": "#8A8", "mesh": "#88A", "sample": "#b06634", "inpaint": "#a1309b", "img2img": "#3f789e",
           "export": "#8AA", "material": "#a88a3f"}


def model_hints(filename: str) -> dict:
    """A loader node's ``properties`` entry naming where ``filename`` can be downloaded (empty when unknown)."""
    if filename not in MODEL_SOURCES:
        return {}
    directory, url = MODEL_SOURCES[filename]
    return {"models": [{"name": filename, "url": url, "directory": directory}]}


def build(variant: Variant, specs: dict[str, NodeSpec]) -> tuple[dict, dict]:
    """(UI workflow, API prompt) of one variant."""
    g = GraphBuilder(specs)
    cams = {"width": variant.view_size, "height": variant.view_size}
    # column 0: models and prompts
    note = g.note(0, "Read me: models and stages", variant.note, height=420 if variant.refine else 300)
    g.skip(0, GROUP_GAP)
    ckpt = g.add("CheckpointLoaderSimple", 0, title="Load Checkpoint", widgets={"ckpt_name": variant.checkpoint},
                 properties=model_hints(variant.checkpoint))
    cnet = g.add("ControlNetLoader", 0, title="Load depth ControlNet",
                 widgets={"control_net_name": variant.controlnet}, properties=model_hints(variant.controlnet))
    # the cameras first: the prompt node gives each sampling camera its own prompt (placed in column 1 below)
    load = g.add("GTexLoadMesh", 1, title="Load mesh", widgets={"mesh_file": variant.mesh})
    unwrap = g.add("GTexUVUnwrap", 1, title="UV unwrap", widgets={"texture_size": variant.texture_size},
                   inputs={"mesh": load.out("mesh")})
    sample_cams = g.add("GTexCameraSet", 1, title="Sampling cameras (4)",
                        widgets={"preset": "paper_sampling", **cams})
    pos = g.add("GTexViewPrompts", 0, title="Positive prompt (per view)",
                widgets={"text": EDIT_PROMPT if variant.edit else DEFAULT_PROMPT},
                inputs={"clip": ckpt.out("CLIP"), "cameras": sample_cams.out("cameras")}, color="#232")
    neg = g.add("CLIPTextEncode", 0, title="Negative prompt", widgets={"text": DEFAULT_NEGATIVE},
                inputs={"clip": ckpt.out("CLIP")}, color="#322")
    model, vae = ckpt.out("MODEL"), ckpt.out("VAE")
    models = [ckpt, cnet, pos, neg]
    if variant.sampling is not None:
        msd = g.add("ModelSamplingDiscrete", 0, title="Few-step sampling type", inputs={"model": model},
                    widgets={"sampling": variant.sampling, "zsnr": False})
        models.append(msd)
        model = msd.out("MODEL")
    guidance = {} if variant.cfg is None else {"cfg": variant.cfg}
    refine_steps = {} if variant.refine_steps is None else {"steps": variant.refine_steps}
    if variant.style_consistency:
        style = g.add("GTexStyleConsistency", 0, title="Style consistency (joint attention + VAE)"
                      if variant.arch in FLOW_ARCHS else "Style consistency (UNet + VAE)",
                      inputs={"model": model, "vae": vae})
        models.append(style)
        s_model, s_vae = style.out("model"), style.out("vae")
    else:
        s_model, s_vae = model, vae
    g.group("Models and prompt", models, _COLORS["models"])
    g.group("Read me", [note], "#653")

    # column 1: mesh, cameras, schedule
    mesh_nodes = [load, unwrap, sample_cams]
    if variant.refine:
        inpaint_cams = g.add("GTexCameraSet", 1, title="Inpainting cameras (13)",
                             widgets={"preset": "paper_inpainting", **cams})
        img2img_cams = g.add("GTexCameraSet", 1, title="Img2img cameras (8)",
                             widgets={"preset": "paper_img2img", **cams})
        mesh_nodes += [inpaint_cams, img2img_cams]
    g.group("Mesh and cameras", mesh_nodes, _COLORS["mesh"])
    mesh = unwrap.out("mesh")
    edit_inputs: dict = {}
    if variant.edit:
        edit_inputs = _edit_region(g, variant, mesh, sample_cams)

    # column 2: sampling
    sched = g.add("GTexDynamicAlignSchedule", 2, title="Dynamic alignment c(t)",
                  widgets={"preview_steps": variant.steps})
    sampler = g.add("GTexTextureSpaceSampler", 2, title="Texture-space sampler",
                    widgets={"seed": 0, "steps": variant.steps, "texture_size": variant.texture_size, **guidance},
                    inputs={"model": s_model, "positive": pos.out(0), "negative": neg.out(0), "vae": s_vae,
                            "mesh": mesh, "cameras": sample_cams.out("cameras"), "schedule": sched.out("schedule"),
                            "control_net": cnet.out(0), **edit_inputs})
    views_prev = g.add("PreviewImage", 2, title="Sampled views", inputs={"images": sampler.out("views")})
    hints_prev = g.add("PreviewImage", 2, title="Depth hints", inputs={"images": sampler.out("depth_hints")})
    g.group("1 Texture-space sampling", [sched, sampler, views_prev, hints_prev], _COLORS["sample"])
    texture = sampler.out("texture")
    final_cams = sample_cams

    if variant.refine:
        inpaint = g.add("GTexRefInpaint", 3, title="Reference inpainting",
                        widgets={"seed": 1, **guidance, **refine_steps, "canvas": REFINEMENT.canvas,
                                 "min_blank": REFINEMENT.min_blank_percent, "batch_overlap": REFINEMENT.batch_overlap},
                        inputs={"model": model, "positive": pos.out(0), "negative": neg.out(0), "vae": vae,
                                "mesh": mesh, "texture": texture, "coverage": sampler.out("coverage"),
                                "cameras": inpaint_cams.out("cameras"), "control_net": cnet.out(0),
                                "reference_cameras": sample_cams.out("cameras"), **_mask_only(edit_inputs)})
        inpaint_prev = g.add("PreviewImage", 3, title="Reference | inpainted view",
                             inputs={"images": inpaint.out("inpainted_views")})
        g.group("2 Reference-based inpainting", [inpaint, inpaint_prev], _COLORS["inpaint"])
        g.align_columns([3], GROUP_GAP)
        refine = g.add("GTexImg2ImgRefine", 3, title="Img2img refinement",
                       widgets={"seed": 2, **guidance, "steps": REFINEMENT.img2img_steps, **refine_steps,
                                "batch_overlap": REFINEMENT.batch_overlap, "crop_views": REFINEMENT.crop_views},
                       inputs={"model": model, "positive": pos.out(0), "negative": neg.out(0), "vae": vae,
                               "mesh": mesh, "texture": inpaint.out("texture"), "cameras": img2img_cams.out("cameras"),
                               "control_net": cnet.out(0), **_mask_only(edit_inputs)})
        refine_prev = g.add("PreviewImage", 3, title="Refined views", inputs={"images": refine.out("refined_views")})
        g.group("3 Img2img refinement + histogram matching", [refine, refine_prev], _COLORS["img2img"])
        texture = refine.out("texture")
        final_cams = img2img_cams

    # column 4: export and previews (after the material's column in the PBR workflow)
    lit, maps, column = texture, {}, 4
    if variant.pbr:
        texture, maps = _material(g, variant, mesh, final_cams, texture)
        column = 5
    export = g.add("GTexExportGLB", column, title="Export GLB",
                   widgets={"filename_prefix": "GenesisTex/" + variant.name}, inputs={"mesh": mesh, "texture": texture,
                                                                                     **maps})
    preview3d = g.add("Preview3D", column, title="Preview 3D", inputs={"model_file": export.out("glb_path")})
    save_tex = g.add("SaveImage", column, title="Save texture" if not variant.pbr else "Save the lit texture",
                     widgets={"filename_prefix": "GenesisTex/" + variant.name + "_texture"},
                     inputs={"images": lit})
    render = g.add("GTexRenderViews", column, title="Render the result",
                   inputs={"mesh": mesh, "cameras": final_cams.out("cameras"), "texture": texture})
    render_prev = g.add("PreviewImage", column, title="Textured views", inputs={"images": render.out("textured")})
    g.group(f"{column} Export and preview", [export, preview3d, save_tex, render, render_prev], _COLORS["export"])
    ui = g.ui(variant.title)
    return ui, g.api()


def _material(g: GraphBuilder, variant: Variant, mesh, cams, texture) -> tuple:
    """Column 4 of the PBR workflow: views of the painted mesh, Material Estimate, Bake Views per channel. Returns
    the base colour (the baked albedo) and Export GLB's map inputs."""
    views = g.add("GTexRenderViews", 4, title="Views of the painted mesh",
                  inputs={"mesh": mesh, "cameras": cams.out("cameras"), "texture": texture})
    estimate = g.add("GTexMaterialEstimate", 4, title="Material estimate (Marigold IID)",
                     widgets={"model": MARIGOLD_APPEARANCE, "seed": 3}, inputs={"images": views.out("textured")})
    normals = g.add("GTexNormalEstimate", 4, title="Normal estimate (Marigold normals)",
                    widgets={"model": MARIGOLD_NORMALS, "seed": 3}, inputs={"images": views.out("textured")})
    baked = {}
    for key, title, source, channel in (("albedo", "Bake albedo", estimate.out("albedo"), "colour"),
                                        ("metallic_roughness", "Bake roughness + metallic",
                                         estimate.out("metallic_roughness"), "data"),
                                        ("normal", "Bake normals", normals.out("normals"), "normal_camera")):
        baked[key] = g.add("GTexBakeViews", 4, title=title,
                           widgets={"channel": channel, "texture_size": variant.texture_size},
                           inputs={"mesh": mesh, "cameras": cams.out("cameras"), "images": source,
                                   "masks": views.out("mask")})
    albedo_prev = g.add("PreviewImage", 4, title="Albedo per view", inputs={"images": estimate.out("albedo")})
    g.group("4 Material (albedo, roughness, metallic, normals)", [views, estimate, normals, *baked.values(),
                                                                  albedo_prev],
            _COLORS["material"])
    return baked["albedo"].out("texture"), {k: v.out("texture") for k, v in baked.items() if k != "albedo"}


def _edit_region(g: GraphBuilder, variant: Variant, mesh, sample_cams) -> dict:
    """Column 1 below the cameras: the file's texture, the region (a rectangle on view 0) lifted into the texture,
    and the texture seen from the sampling cameras; returns the sampler's edit inputs."""
    own = g.add("GTexMeshTexture", 1, title="Mesh texture (kept outside the region)",
                widgets={"texture_size": variant.texture_size}, inputs={"mesh": mesh})
    side = variant.view_size
    x, y, w, h = edit_stroke_pixels(side)
    blank = g.add("SolidMask", 1, title="View-sized blank", widgets={"value": 0.0, "width": side, "height": side})
    stroke = g.add("SolidMask", 1, title="The stroke", widgets={"value": 1.0, "width": w, "height": h})
    drawn = g.add("MaskComposite", 1, title=f"Stroke on view {EDIT_VIEW}",
                  widgets={"x": x, "y": y, "operation": "add"},
                  inputs={"destination": blank.out(0), "source": stroke.out(0)})
    emask = g.add("GTexEditMask", 1, title="Edit mask (region to repaint)",
                  widgets={"texture_size": variant.texture_size, "view_index": EDIT_VIEW},
                  inputs={"mesh": mesh, "view_mask": drawn.out(0), "cameras": sample_cams.out("cameras")})
    seen = g.add("GTexRenderViews", 1, title="Your texture from the sampling cameras",
                 inputs={"mesh": mesh, "cameras": sample_cams.out("cameras"), "texture": own.out("texture")})
    seen_prev = g.add("PreviewImage", 1, title="Your texture, sampling views 0-3",
                      inputs={"images": seen.out("textured")})
    g.group("Region to repaint", [own, blank, stroke, drawn, emask, seen, seen_prev], "#a88")
    return {"texture": own.out("texture"), "edit_mask": emask.out("edit_mask")}


def _mask_only(edit_inputs: dict) -> dict:
    return {"edit_mask": edit_inputs["edit_mask"]} if edit_inputs else {}


def build_all(specs: dict[str, NodeSpec]) -> dict[str, tuple[dict, dict]]:
    return {name: build(v, specs) for name, v in VARIANTS.items()}
