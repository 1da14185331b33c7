"""``demo``: a shipped workflow on the bundled mesh with tiny random-weight models, and turntable pictures.

:func:`run_demo` runs in a private input folder and writes a GLB, its texture and a turntable strip
(:func:`turntable`, rendered by our own renderer with the report's ``evaluation.report.turntable_views``). The
textures are structured noise: this shows that the pipeline runs, not what real checkpoints paint.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ...gtex_core import DEMO_MESH
from ..engine import HostOptions
from ..errors import RunError
from ..workflows import Overrides, shipped
from .single import execute, prepare, start_engine, written_files


def turntable(glb_path: Path, out_png: Path, views: int = 8, size: int = 256, elevation: float = 15.0) -> Path:
    """A PNG strip of the exported GLB rendered from ``views`` azimuths (our renderer, the GLB's own texture)."""
    import torch

    from ...gtex_core import export as gexport
    from ...gtex_core import loading as gloading
    from ...gtex_core.evaluation.report import turntable_views

    strip = torch.cat(list(turntable_views(gloading.load_mesh(str(glb_path)), None, views, size, elevation)), dim=1)
    with open(out_png, "xb") as fh:  # never overwrite
        fh.write(gexport.texture_to_png(strip))
    return out_png


def run_demo(comfy_path: Path, output_dir: Path, workflow_name: str = "genesistex_paper_sd15", mesh=None,
             progress=None, host_options: HostOptions | None = None) -> dict:
    """The shipped workflow on the bundled mesh with tiny random-weight models, in a private input folder.
    Returns {"glb", "turntable", "texture"} paths."""
    if workflow_name not in shipped.VARIANTS:
        raise RunError(f"demo runs a shipped workflow: one of {list(shipped.VARIANTS)}")
    variant = shipped.VARIANTS[workflow_name]
    output_dir = Path(output_dir).resolve()
    input_dir = Path(tempfile.mkdtemp(prefix="genesistex_demo_input_"))
    host = start_engine(comfy_path, output_dir, tiny_models=True, input_dir=input_dir, host_options=host_options)
    prompt = prepare(host, workflow_name, Overrides(), mesh or DEMO_MESH, tiny_models=True,
                     arch=variant.arch)
    result = execute(host, prompt, progress, label="demo")
    files = written_files(host, result)
    glb = next(f for f in files if f.endswith(".glb"))
    texture = next((f for f in files if f.endswith(".png")), "")
    strip = turntable(Path(glb), Path(glb).with_name(Path(glb).stem.rstrip("_") + "_turntable.png"))
    return {"glb": glb, "turntable": str(strip), "texture": texture, "result": result}
