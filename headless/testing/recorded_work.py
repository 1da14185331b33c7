"""The model work the nodes make the host do, recorded, beside the oracle pipeline's count of the same settings
(for the test and the benchmark that check the figures we publish).

:func:`recorded_prompt` puts the tiny-model package's recorder (``GTexTestRecordModel``) in front of the model of
each stage of a shipped workflow's API prompt; after the run, the recorder's ``RECORDS`` hold every diffusion
model call's (batch, latent height, latent width). :func:`oracle_work` runs the oracle pipeline on the same mesh,
unwrapped as the workflow's UV Unwrap does for that texture size (the layout decides the blank areas the
refiners paint), with the shipped refinement settings.
"""

from __future__ import annotations

import dataclasses

#: stage node -> (the oracle's stage name, the index of the node's info output)
STAGES = {"GTexTextureSpaceSampler": ("sampling", 4), "GTexRefInpaint": ("inpainting", 4),
          "GTexImg2ImgRefine": ("img2img", 2)}


def recorded_prompt(prompt: dict, tag: str) -> tuple[dict, dict]:
    """A copy of ``prompt`` with a recorder in front of each stage's model; returns it and
    {stage node id: the recorder's tag} (``tag``/class type)."""
    out = {k: {**v, "inputs": dict(v.get("inputs") or {})} for k, v in prompt.items()}
    tags = {}
    for nid, node in list(out.items()):
        if node["class_type"] in STAGES:
            tags[nid] = f"{tag}/{node['class_type']}"
            out[f"record_{nid}"] = {"class_type": "GTexTestRecordModel",
                                    "inputs": {"model": node["inputs"]["model"], "tag": tags[nid]}}
            node["inputs"]["model"] = [f"record_{nid}", 0]
    return out, tags


def work_of(calls: list) -> tuple[int, int]:
    """(calls, latent pixels) of recorded (batch, height, width) calls."""
    return len(calls), sum(b * h * w for b, h, w in calls)


def oracle_work(mesh_file: str, view_size: int, texture_size: int, steps: int) -> dict:
    """stage -> (calls, latent pixels) of the oracle pipeline at the shipped workflow's settings with ``steps`` in
    every stage."""
    from ...gtex_core import loading as gloading
    from ...gtex_core import uv as guv
    from ...gtex_core.evaluation import oracle
    from ..workflows import shipped

    mesh = oracle.evaluation_mesh(gloading.load_mesh(mesh_file), guv.UnwrapOptions(texture_size=texture_size))
    config = dataclasses.replace(oracle.PipelineConfig(view_size=view_size, texture_size=texture_size),
                                 **{**shipped.REFINEMENT.oracle_settings(), "steps": steps, "inpaint_steps": steps,
                                    "img2img_steps": steps})
    result = oracle.run_pipeline(mesh, config, oracle.ground_truth_texture(mesh, texture_size))
    return {s.name: (s.work.calls, s.work.latent_pixels) for s in result.stages}
