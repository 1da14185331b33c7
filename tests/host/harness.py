"""The host tests' harness: the package's headless engine, re-exported in one namespace, plus prompt builders.

The engine itself is ``comfyui_genesistex.headless.engine`` (``start_host``, ``Host``, ``PromptResult``, where
ComfyUI is); the errors are ``comfyui_genesistex.headless.errors``, ``PromptBuilder`` is
``comfyui_genesistex.headless.workflows``'. Tests import this module only, so they do not depend on how those
packages are cut.
"""

from comfyui_genesistex.headless.engine import (  # noqa: F401  (re-exported for the tests)
    CLIENT_ID,
    DEFAULT_COMFYUI_PATH,
    ENV_COMFYUI_PATH,
    PLUGIN_DIR_NAME,
    REPO_ROOT,
    REQUIRED_CORE_NODES,
    TINY_MODELS_DIR,
    TINY_MODELS_DIR_NAME,
    Host,
    HostOptions,
    PromptResult,
    StubServer,
    find_comfyui_path,
    host_version,
    start_host,
)
from comfyui_genesistex.headless.errors import (  # noqa: F401
    HarnessError,
    HostLoadError,
    HostNotFoundError,
    PromptExecutionError,
    PromptValidationError,
)
from comfyui_genesistex.headless.workflows import PromptBuilder

# ---------------------------------------------------------------------------- prompt builders of the tests


def tiny_txt2img_prompt(
    host,
    *,
    model_seed: int = 0,
    arch: str = "sd15",
    seed: int = 1,
    steps: int = 2,
    cfg: float = 5.0,
    sampler_name: str = "euler",
    scheduler: str = "normal",
    width: int = 64,
    height: int = 64,
    batch_size: int = 1,
    positive: str = "a yellow rubber duck",
    negative: str = "blurry",
    filename_prefix: str = "gtex_test",
) -> dict:
    """An API-format txt2img prompt on the tiny models, built from ``host``'s node definitions.

    Node ids: ``ckpt`` (GTexTestTinyCheckpoint: MODEL, CLIP, VAE), ``pos`` and
    ``neg`` (CLIPTextEncode), ``latent`` (EmptyLatentImage), ``sampler``
    (KSampler), ``decode`` (VAEDecode: IMAGE) and ``save`` (SaveImage).
    """
    g = PromptBuilder.for_nodes(host.node_class_mappings)
    ckpt = g.add("ckpt", "GTexTestTinyCheckpoint", seed=model_seed, arch=arch)
    pos = g.add("pos", "CLIPTextEncode", text=positive, clip=ckpt[1])
    neg = g.add("neg", "CLIPTextEncode", text=negative, clip=ckpt[1])
    latent = g.add("latent", "EmptyLatentImage", width=width, height=height, batch_size=batch_size)
    sampler = g.add("sampler", "KSampler", model=ckpt[0], positive=pos, negative=neg, latent_image=latent,
                    seed=seed, steps=steps, cfg=cfg, sampler_name=sampler_name, scheduler=scheduler, denoise=1.0)
    decode = g.add("decode", "VAEDecode", samples=sampler, vae=ckpt[2])
    g.add("save", "SaveImage", images=decode, filename_prefix=filename_prefix)
    return g.prompt()


def add_controlnet(
    prompt: dict,
    hint: list,
    *,
    control_seed: int = 0,
    strength: float = 1.0,
    start_percent: float = 0.0,
    end_percent: float = 1.0,
) -> dict:
    """Insert a tiny ControlNet into a :func:`tiny_txt2img_prompt` graph (in place).

    ``hint`` is a link ``[node_id, slot]`` to an IMAGE (one hint per latent
    in the batch, in batch order). Adds ``cnet`` (GTexTestTinyControlNet) and
    ``cnet_apply`` (ControlNetApplyAdvanced) and feeds the sampler from it.
    Returns the prompt.
    """
    arch = prompt["ckpt"]["inputs"].get("arch", "sd15")
    prompt["cnet"] = {"class_type": "GTexTestTinyControlNet", "inputs": {"seed": control_seed, "arch": arch}}
    prompt["cnet_apply"] = {"class_type": "ControlNetApplyAdvanced", "inputs": {
        "positive": prompt["sampler"]["inputs"]["positive"],
        "negative": prompt["sampler"]["inputs"]["negative"],
        "control_net": ["cnet", 0], "image": list(hint), "strength": strength,
        "start_percent": start_percent, "end_percent": end_percent}}
    prompt["sampler"]["inputs"]["positive"] = ["cnet_apply", 0]
    prompt["sampler"]["inputs"]["negative"] = ["cnet_apply", 1]
    return prompt


def plugin_module(host, name: str):
    """The plugin's module ``name`` (e.g. "nodes._diffusion") as the host loaded it: the object its nodes use.

    The host imports the plugin under a name of its own (the folder name, or its path on newer hosts); the package
    installed for development (``comfyui_genesistex``) is a different module object from the same files."""
    import sys

    prefixes = (f"{PLUGIN_DIR_NAME}.", f"{host.custom_nodes_dir / PLUGIN_DIR_NAME}.")  # March 2024, v0.3.64
    found = [mod for key, mod in list(sys.modules.items()) if key in (p + name for p in prefixes)]
    if len(found) != 1:
        raise KeyError(f"expected one host-loaded {name} (as {' or '.join(p + name for p in prefixes)}), "
                       f"found {len(found)}")
    return found[0]
