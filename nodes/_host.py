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
