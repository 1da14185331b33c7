"""One headless run of a workflow, as the CLI's ``run`` does it: load, override, check, validate, execute.

Everything is checked before the engine works: the workflow file (format, node types, inputs), the model files
the loaders name (with the list of what is available), and the mesh. Outputs go only under the chosen output
folder; exports never overwrite; input meshes are copied, never moved or changed (:mod:`.staging`). The pieces
(:func:`prepare`, :func:`execute`, :func:`written_files`) are shared by :mod:`.batch`, :mod:`.demo` and the report.
This module does not parse command lines (``cli.py`` does), does not read workflow files itself
(:mod:`..workflows.files` does) and does not start ComfyUI itself (:mod:`..engine.host` does).
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import sys
import tempfile
import threading
from pathlib import Path

from ..engine import HostOptions, errors_held_back, start_host
from ..errors import PromptValidationError, RunError, RunInterrupted, WorkflowError
from ..workflows import Overrides, apply_overrides, guess_arch, load_prompt, model_files_needed, swap_loaders
from .estimators import missing_estimator_models, provide_tiny_estimators
from .progress import ProgressPrinter
from .staging import stage_mesh

# ---------------------------------------------------------------------------- the engine


def start_engine(comfy_path: Path, output_dir: Path | None, tiny_models: bool, input_dir: Path | None = None,
                 host_options: HostOptions | None = None):
    """The ComfyUI engine on the installation: its models (and extra_model_paths.yaml), its input folder unless
    ``input_dir`` is given, our plugin as the only custom node package; device and precision as ComfyUI decides
    unless ``host_options`` say otherwise."""
    if not (comfy_path / "nodes.py").is_file():
        raise RunError(f"no ComfyUI at {comfy_path}")
    workdir = Path(tempfile.mkdtemp(prefix="genesistex_run_"))
    host = start_host(workdir, comfy_path, load_plugin=True, load_tiny_models=tiny_models,
                      input_dir=input_dir or comfy_path / "input", output_dir=output_dir or comfy_path / "output",
                      options=host_options)
    if not getattr(host, "_gtex_described", False):
        sys.stderr.write(host.describe() + "\n")
        host._gtex_described = True
    extra = comfy_path / "extra_model_paths.yaml"
    if extra.is_file() and not getattr(host, "_gtex_extra_paths", False):
        try:
            from utils.extra_config import load_extra_path_config  # ComfyUI 2024-09+
        except ImportError:
            load_extra_path_config = None
        if load_extra_path_config is not None:
            load_extra_path_config(str(extra))
        host._gtex_extra_paths = True
    if output_dir is not None:
        host.set_output_directory(output_dir)
    return host


def check_model_files(host, prompt: dict) -> None:
    """Every model file the loaders name exists; otherwise say which is missing and what is there."""
    problems = []
    for nid, folder, name in model_files_needed(prompt):
        available = host.folder_paths.get_filename_list(folder)
        if name not in available:
            shown = ", ".join(available[:20]) + (" ..." if len(available) > 20 else "") if available else "none"
            flag = "--checkpoint" if folder == "checkpoints" else "--controlnet"
            problems.append(f"node {nid}: {folder} file '{name}' not found in "
                            f"{host.folder_paths.get_folder_paths(folder)}; available: {shown} (pick one with "
                            f"{flag} NAME)")
    problems += missing_estimator_models(host.folder_paths, prompt)
    if problems:
        raise RunError("missing model files:\n  " + "\n  ".join(problems))


def overrides_from_args(args) -> Overrides:
    """The :class:`~..workflows.overrides.Overrides` the ``run``/``batch``/``report`` command-line arguments ask for."""
    return Overrides(prompt=args.prompt, negative=args.negative, seed=args.seed,
                     checkpoint=args.checkpoint, controlnet=args.controlnet,
                     steps=getattr(args, "steps_all", None), view_size=getattr(args, "view_size_all", None),
                     texture_size=getattr(args, "texture_size_all", None), lora=getattr(args, "lora", None),
                     lora_strength=getattr(args, "lora_strength", 1.0))


def prepare(host, workflow_name: str, overrides: Overrides, mesh: str | Path | None,
            tiny_models: bool, arch: str | None = None) -> dict:
    """The API prompt to run: loaded, overridden, loaders swapped (tiny models), model files checked, validated
    by the host's own validator. Raises RunError before any work."""
    prompt = load_prompt(workflow_name, host)
    ov = dataclasses.replace(overrides, mesh=stage_mesh(host, mesh)) if mesh is not None else overrides
    try:
        prompt = apply_overrides(prompt, ov)
    except WorkflowError as exc:
        raise RunError(str(exc)) from None
    if tiny_models:
        prompt = swap_loaders(prompt, arch or guess_arch(prompt))
        provide_tiny_estimators(host.folder_paths, prompt, host.workdir)
    else:
        check_model_files(host, prompt)
    try:
        host.validate_prompt(prompt)
    except PromptValidationError as exc:
        raise RunError(f"the workflow does not validate in this ComfyUI:\n{exc}") from None
    return prompt


@contextlib.contextmanager
def stop_on_ctrl_c(host):
    """While a prompt runs, the first Ctrl-C asks the host to stop at its next step boundary (the host's interrupt,
    the UI's Cancel: nodes and samplers check it between steps); a second one stops at once (KeyboardInterrupt).
    Signal handlers live in the main thread only; elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    presses = []

    def on_sigint(signum, frame):
        presses.append(signum)
        if len(presses) > 1:
            raise KeyboardInterrupt
        sys.stderr.write("\nstopping at the next step (Ctrl-C again stops at once)\n")
        host.model_management.interrupt_current_processing(True)

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def execute(host, prompt: dict, progress: ProgressPrinter | None, label: str = "", fresh: bool = True):
    """Run a prepared prompt; RunError (naming the failing node: a GTexError's message only, other exceptions with
    their traceback) when it did not finish, RunInterrupted (with ``written``: what the run wrote before it stopped)
    when Ctrl-C stopped it. ``fresh``: no node outputs cached from earlier runs (batches pass False so loaded
    models are reused between items)."""
    if progress is not None:
        progress.start(prompt, label)
        host.server.listeners.append(progress)
    try:
        # The executor logs a failing node's traceback; the RunError below reports it (one line for a GTexError).
        with stop_on_ctrl_c(host), errors_held_back(host.execution.__file__):
            result = host.run_prompt(prompt, fresh_executor=fresh, check=False)
    finally:
        if progress is not None:
            host.server.listeners.remove(progress)
    if result.interrupted:
        at = next((f"{e.get('node_type')} (node {e.get('node_id')})" for e in result.errors if e.get("node_id")),
                  "a node")
        exc = RunInterrupted(f"interrupted in {at}")
        exc.written = written_files(host, result)
        raise exc
    if not result.success or result.errors:
        raise RunError(f"the workflow failed: {result.error_summary(brief_gtex_errors=True).strip()}")
    return result


def remove_written(host, paths: list[str]) -> list[str]:
    """Delete files an interrupted run wrote (only under the host's output folder); returns what was removed."""
    root = Path(host.output_dir).resolve()
    removed = []
    for p in map(Path, paths):
        # a GLB's sidecar (prefix_00001_.genesistex.json) shares its counter but is not in the UI outputs
        for f in (p, p.with_name(p.name[:-4] + ".genesistex.json")) if p.suffix == ".glb" else (p,):
            if f.resolve().is_relative_to(root) and f.is_file():
                f.unlink()
                removed.append(str(f))
    return removed


def written_files(host, result) -> list[str]:
    """Absolute paths of what the output nodes wrote (GLBs, saved images) in this run."""
    out = []
    for node in result.outputs.values():
        for key in ("3d", "images"):
            for item in node.get(key, []) or []:
                if isinstance(item, dict) and item.get("type", "output") == "output":
                    out.append(str(Path(host.output_dir) / item.get("subfolder", "") / item["filename"]))
    return out


def run_workflow(comfy_path: Path, workflow_name: str, overrides: Overrides, mesh=None,
                 output_dir: Path | None = None, tiny_models: bool = False, progress=None,
                 host_options: HostOptions | None = None) -> dict:
    """``run``: one workflow on the installation; {"result", "prompt", "written" (absolute paths)}."""
    host = start_engine(comfy_path, output_dir, tiny_models, host_options=host_options)
    prompt = prepare(host, workflow_name, overrides, mesh, tiny_models)
    try:
        result = execute(host, prompt, progress)
    except RunInterrupted as exc:  # one run's outputs belong together: none of an unfinished run is kept
        removed = remove_written(host, exc.written)
        raise RunInterrupted(f"{exc}; " + (f"removed what it had written ({', '.join(removed)})" if removed
                                           else "it had written nothing")) from None
    return {"result": result, "prompt": prompt, "written": written_files(host, result)}
