"""Changing API-format prompts: the ``run``/``batch`` overrides (:class:`Overrides`), LoRA insertion, loader swaps.

:func:`apply_overrides` puts the command line's prompt, seed, model files, sizes and LoRA into a workflow, and
fails (WorkflowError) when the workflow has nowhere to put one; :func:`swap_loaders` (and ``swap_loaders_ui`` for
the UI format) replace the checkpoint and ControlNet loaders by the tiny random-weight ones (of the architecture
:func:`guess_arch` reads from the workflow); :func:`model_files_needed` lists the files the core loaders will read.
Reading and converting workflows is :mod:`.conversion`'s. Functions never modify their inputs; they return new
dicts.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

from ..errors import WorkflowError
from .conversion import SEED_NAMES


def swap_loaders(prompt: dict, arch: str = "sd15", seed: int = 0) -> dict:
    """A copy of an API prompt with CheckpointLoaderSimple and ControlNetLoader replaced by the tiny
    random-weight loaders (same outputs in the same order); nothing else changes."""
    out = copy.deepcopy(prompt)
    swaps = {"CheckpointLoaderSimple": "GTexTestTinyCheckpoint", "ControlNetLoader": "GTexTestTinyControlNet"}
    for node in out.values():
        if node.get("class_type") in swaps:
            node["class_type"] = swaps[node["class_type"]]
            node["inputs"] = {"seed": seed, "arch": arch}
    return out


def swap_loaders_ui(ui: dict, arch: str = "sd15", seed: int = 0) -> dict:
    """:func:`swap_loaders` for a UI-format workflow."""
    out = copy.deepcopy(ui)
    swaps = {"CheckpointLoaderSimple": "GTexTestTinyCheckpoint", "ControlNetLoader": "GTexTestTinyControlNet"}
    for node in out["nodes"]:
        if node.get("type") in swaps:
            node["type"] = swaps[node["type"]]
            node["widgets_values"] = [seed, "fixed", arch]  # the frontend adds "control after generate" to seeds
            node.setdefault("properties", {})["Node name for S&R"] = node["type"]
    return out


def guess_arch(prompt: dict) -> str:
    """The tiny-model architecture for a workflow: SDXL when its checkpoint name says so; the "lite" tiny models
    since workflows render full-size views."""
    names = " ".join(str(n["inputs"].get("ckpt_name", "")) for n in prompt.values()).lower()
    return "sdxl_lite" if "xl" in names else "sd15_lite"


@dataclass
class Overrides:
    """What ``run``/``batch`` may change in a workflow; None leaves the workflow's value."""

    mesh: str | None = None  # GTexLoadMesh.mesh_file (a path relative to the input folder)
    prompt: str | None = None
    negative: str | None = None
    seed: int | None = None
    checkpoint: str | None = None
    controlnet: str | None = None
    filename_prefix: str | None = None  # GTexExportGLB / SaveImage
    steps: int | None = None  # every GenesisTex sampler and refiner
    view_size: int | None = None  # every GTexCameraSet (width and height)
    texture_size: int | None = None  # GTexUVUnwrap, GTexTextureSpaceSampler and GTexBakeViews (the maps)
    lora: str | None = None  # a LoraLoader between the checkpoint and every MODEL/CLIP user
    lora_strength: float = 1.0


#: The nodes whose ``steps`` the --steps override sets.
STEP_NODES = ("GTexTextureSpaceSampler", "GTexRefInpaint", "GTexImg2ImgRefine")


def _nodes_of(prompt: dict, class_type: str) -> list[tuple[str, dict]]:
    return [(k, v) for k, v in prompt.items() if v.get("class_type") == class_type]


#: Nodes whose ``text`` widget is a prompt (--prompt/--negative set it).
TEXT_ENCODERS = ("CLIPTextEncode", "GTexViewPrompts")


def _text_encoders_feeding(prompt: dict, input_name: str) -> list[str]:
    """Ids of text encoders (:data:`TEXT_ENCODERS`) whose output reaches an input called ``input_name``
    (positive/negative), directly or through conditioning nodes (e.g. ControlNetApply) that pass it on in the same
    slot name."""
    found = []

    def walk(link, depth=0):
        if not isinstance(link, list) or depth > 16:
            return
        src = prompt.get(str(link[0]))
        if src is None:
            return
        if src["class_type"] in TEXT_ENCODERS:
            if str(link[0]) not in found:
                found.append(str(link[0]))
            return
        nxt = src["inputs"].get(input_name) or src["inputs"].get("conditioning")
        walk(nxt, depth + 1)

    for node in prompt.values():
        walk(node.get("inputs", {}).get(input_name))
    return found


def prompt_text(prompt: dict, input_name: str = "positive", default: str = "") -> str:
    """The text of the first text encoder feeding ``input_name`` (the workflow's own prompt)."""
    ids = _text_encoders_feeding(prompt, input_name)
    return str(prompt[ids[0]]["inputs"].get("text", default)) if ids else default


def apply_overrides(prompt: dict, ov: Overrides) -> dict:
    """A copy of ``prompt`` with the overrides applied. Raises WorkflowError when the workflow has nowhere to
    put one (e.g. --prompt on a workflow without a text encoder feeding 'positive')."""
    out = copy.deepcopy(prompt)

    def need(nodes, what, flag):
        if not nodes:
            raise WorkflowError(f"{flag} given, but the workflow has no {what}")
        return nodes

    if ov.mesh is not None:
        for _nid, n in need(_nodes_of(out, "GTexLoadMesh"), "GTexLoadMesh node", "--mesh"):
            n["inputs"]["mesh_file"] = ov.mesh
    for text, name, flag in ((ov.prompt, "positive", "--prompt"), (ov.negative, "negative", "--negative")):
        if text is None:
            continue
        ids = need(_text_encoders_feeding(out, name), f"text encoder feeding a '{name}' input", flag)
        for nid in ids:
            out[nid]["inputs"]["text"] = text
    if ov.seed is not None:
        hits = [(k, n) for k, n in out.items() for s in SEED_NAMES if s in n["inputs"]
                and not isinstance(n["inputs"][s], list) and not n["class_type"].startswith("GTexTest")]
        for _nid, n in need(hits, "seed input", "--seed"):
            for s in SEED_NAMES:
                if s in n["inputs"]:
                    n["inputs"][s] = int(ov.seed)
    for value, ctype, key, flag in ((ov.checkpoint, "CheckpointLoaderSimple", "ckpt_name", "--checkpoint"),
                                    (ov.controlnet, "ControlNetLoader", "control_net_name", "--controlnet")):
        if value is None:
            continue
        for _nid, n in need(_nodes_of(out, ctype), f"{ctype} node", flag):
            n["inputs"][key] = value
    for value, targets, flag in ((ov.steps, [(c, ("steps",)) for c in STEP_NODES], "--steps"),
                                 (ov.view_size, [("GTexCameraSet", ("width", "height"))], "--view-size"),
                                 (ov.texture_size, [("GTexUVUnwrap", ("texture_size",)),
                                                    ("GTexTextureSpaceSampler", ("texture_size",)),
                                                    ("GTexBakeViews", ("texture_size",))],
                                  "--texture-size")):
        if value is None:
            continue
        if int(value) < 1:
            raise WorkflowError(f"{flag} must be a positive number, got {value}")
        hits = [(n, keys) for ctype, keys in targets for _, n in _nodes_of(out, ctype)]
        for n, keys in need(hits, " or ".join(c for c, _ in targets) + " node", flag):
            for key in keys:
                n["inputs"][key] = int(value)
    if ov.lora is not None:
        _insert_lora(out, ov.lora, float(ov.lora_strength), need)
    if ov.filename_prefix is not None:
        for ctype in ("GTexExportGLB", "SaveImage"):
            for _nid, n in _nodes_of(out, ctype):
                old = n["inputs"].get("filename_prefix", "")
                tail = old.rsplit("/", 1)[-1] if old else ctype
                n["inputs"]["filename_prefix"] = f"{ov.filename_prefix}/{tail}"
    return out


def _insert_lora(prompt: dict, lora: str, strength: float, need) -> None:
    """Put a core LoraLoader after every CheckpointLoaderSimple: its MODEL and CLIP users take the LoRA's."""
    for nid, _ in need(_nodes_of(prompt, "CheckpointLoaderSimple"), "CheckpointLoaderSimple node", "--lora"):
        lid = f"{nid}_lora"
        while lid in prompt:
            lid += "_"
        for node in prompt.values():
            for key, value in node["inputs"].items():
                if isinstance(value, list) and len(value) == 2 and str(value[0]) == str(nid) and value[1] in (0, 1):
                    node["inputs"][key] = [lid, value[1]]
        prompt[lid] = {"class_type": "LoraLoader", "inputs": {
            "model": [nid, 0], "clip": [nid, 1], "lora_name": lora, "strength_model": strength,
            "strength_clip": strength}}


def model_files_needed(prompt: dict) -> list[tuple[str, str, str]]:
    """(node id, folder name, file name) for every model file the prompt's core loaders read."""
    wanted = {"CheckpointLoaderSimple": ("ckpt_name", "checkpoints"),
              "ControlNetLoader": ("control_net_name", "controlnet"), "LoraLoader": ("lora_name", "loras")}
    out = []
    for nid, n in prompt.items():
        if n.get("class_type") in wanted:
            key, folder = wanted[n["class_type"]]
            value = n["inputs"].get(key)
            if isinstance(value, str):
                out.append((nid, folder, value))
    return out
