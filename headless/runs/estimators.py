"""The Marigold model folders a workflow's estimate nodes name (Material Estimate, Normal Estimate): checked before
a run like the loaders' files (what is missing, where it goes, where to get it), or, with ``--tiny-models``, tiny
random-weight pipelines written under those names in the run's own folder (nothing downloaded, nothing written
into the user's models)."""

from __future__ import annotations

import os
from pathlib import Path

#: The estimate nodes and the kind of tiny pipeline that stands in for their model.
ESTIMATORS = {"GTexMaterialEstimate": "appearance", "GTexNormalEstimate": "normals"}
FOLDER = "marigold"


def estimator_models(prompt: dict) -> list[tuple[str, str, str]]:
    """(node id, class type, folder name) of every estimate node with a model named in the prompt."""
    return [(nid, n["class_type"], n["inputs"]["model"]) for nid, n in prompt.items()
            if n.get("class_type") in ESTIMATORS and isinstance((n.get("inputs") or {}).get("model"), str)]


def marigold_roots(folder_paths) -> list[Path]:
    """The host's ``marigold`` model folders: extra_model_paths' first, then models/marigold."""
    roots = [Path(p) for p in folder_paths.folder_names_and_paths.get(FOLDER, ([], set()))[0]]
    default = Path(folder_paths.models_dir) / FOLDER
    return roots + ([default] if default not in roots else [])


def _safe_name(name: str) -> str:
    return os.path.basename(name.replace("\\", "/"))


def missing_estimator_models(folder_paths, prompt: dict) -> list[str]:
    """One line per estimate node whose model folder is in none of the host's marigold folders."""
    roots = marigold_roots(folder_paths)
    problems = []
    for nid, class_type, name in estimator_models(prompt):
        safe = _safe_name(name)
        if safe and any((root / safe / "model_index.json").is_file() for root in roots):
            continue
        problems.append(f"node {nid} ({class_type}): Marigold model folder '{name}' not found in "
                        f"{[str(r) for r in roots]}; download the whole folder of prs-eth/{safe or name} from "
                        f"Hugging Face (model_index.json, unet/, vae/, text_encoder/, tokenizer/, scheduler/) into "
                        f"{roots[-1] / (safe or 'NAME')}, or try the graph with --tiny-models")
    return problems


def provide_tiny_estimators(folder_paths, prompt: dict, workdir: Path) -> list[Path]:
    """Tiny pipelines under the names the prompt's estimate nodes give, in ``workdir``/marigold, which is put
    first among the host's marigold folders for this process. Returns the folders written."""
    wanted = estimator_models(prompt)
    if not wanted:
        return []
    from ..testing import tiny_marigold

    root = Path(workdir) / FOLDER
    written = []
    for _, class_type, name in wanted:
        safe = _safe_name(name)
        kind = "lighting" if ESTIMATORS[class_type] == "appearance" and "lighting" in safe else ESTIMATORS[class_type]
        if safe and not (root / safe / "model_index.json").is_file():
            written.append(tiny_marigold.write_tiny_marigold(root / safe, kind))
    paths = marigold_roots(folder_paths)
    folder_paths.folder_names_and_paths[FOLDER] = ([str(root)] + [str(p) for p in paths if p != root], set())
    return written
