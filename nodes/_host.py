"""The few host services our nodes use, imported lazily so the plugin package imports without ComfyUI."""

from __future__ import annotations

import os


def input_directory() -> str:
    import folder_paths

    return folder_paths.get_input_directory()


def output_directory() -> str:
    import folder_paths

    return folder_paths.get_output_directory()


def annotated_input_path(name: str) -> str:
    """Resolve a combo value (optionally annotated "[input]"/"[output]") the way core loaders do."""
    import folder_paths

    return folder_paths.get_annotated_filepath(name)


def is_inside(root: str, path: str) -> bool:
    root = os.path.realpath(root)
    return os.path.commonpath([root, os.path.realpath(path)]) == root


def check_interrupted() -> None:
    """Raise the host's interrupt exception if the user pressed Cancel."""
    import comfy.model_management

    comfy.model_management.throw_exception_if_processing_interrupted()


def available_memory(device=None) -> tuple[int, str]:
    """(bytes, what they are) that work on ``device`` (None: the CPU) can have: the system memory available now
    for the CPU; a GPU's whole memory (the host moves models off it on demand, so refusing only what cannot fit
    at all)."""
    import torch

    device = torch.device("cpu") if device is None else torch.device(device)
    if device.type == "cpu":
        try:
            import psutil  # a ComfyUI requirement

            return int(psutil.virtual_memory().available), "system memory"
        except ImportError:
            with open("/proc/meminfo") as fh:
                for line in fh:
                    if line.startswith("MemAvailable:"):
                        return int(line.split()[1]) * 1024, "system memory"
            return 1 << 62, "system memory"
    import comfy.model_management as mm

    return int(mm.get_total_memory(device)), f"{device} memory"


def progress_bar(total: int):
    import comfy.utils

    return comfy.utils.ProgressBar(total)


def metadata_disabled() -> bool:
    """True when ComfyUI runs with ``--disable-metadata`` (save nodes then write no prompt or workflow)."""
    try:
        from comfy.cli_args import args
    except ImportError:
        return False
    return bool(getattr(args, "disable_metadata", False))


class _PlainMesh:
    """A MESH for hosts without one (before core's 3D nodes): the fields of newer hosts' MESH, by name."""

    def __init__(self, vertices, faces, uvs=None, vertex_colors=None, texture=None, vertex_counts=None,
                 face_counts=None):
        self.vertices, self.faces, self.uvs = vertices, faces, uvs
        self.vertex_colors, self.texture = vertex_colors, texture
        self.vertex_counts, self.face_counts = vertex_counts, face_counts


def core_mesh_class():
    """The host's own MESH class: ``comfy_api``'s geometry type on newer hosts, ``comfy_extras.nodes_hunyuan3d``'s
    on v0.3.x, or a plain one with the same field names on hosts that have no 3D nodes."""
    import importlib

    for module, name in (("comfy_api.latest._util.geometry_types", "MESH"), ("comfy_extras.nodes_hunyuan3d", "MESH")):
        try:
            cls = getattr(importlib.import_module(module), name, None)
        except Exception:  # an optional host module that fails to import is as good as absent
            cls = None
        if cls is not None:
            return cls
    return _PlainMesh


def make_core_mesh(fields: dict):
    """An instance of :func:`core_mesh_class` from ``fields``; fields its constructor does not take (UVs and
    texture on v0.3.x) are set as attributes, which core nodes ignore and our loader reads back."""
    import inspect

    cls = core_mesh_class()
    try:
        params = inspect.signature(cls).parameters
    except (TypeError, ValueError):
        params = {}
    accepted = {k: v for k, v in fields.items() if k in params}
    obj = cls(**accepted)
    for key, value in fields.items():
        if key not in accepted:
            setattr(obj, key, value)
    return obj
