"""The one ComfyUI engine in this process: :func:`start_host`, the :class:`Host` it returns, and its options.

Loads a real ComfyUI (the two that ``scripts/install_host.py`` installs, v0.3.75 and the March 2024 engine, or any
checkout in between, tested with v0.3.64) into this process, with ComfyUI's device, precision and cache options
set from :class:`~.options.HostOptions` before its model management loads, its builtin nodes, and custom node
packages (this plugin, the tiny models). How each ComfyUI generation is driven (executor, caches, node
initialisation, validation, progress) is read from the host by :mod:`.host_api`, the one place for the differences.
ComfyUI keeps its state in module globals (``nodes.NODE_CLASS_MAPPINGS``, ``folder_paths``,
``comfy.model_management``), so there is one host per process: :func:`start_host` returns the same :class:`Host`
on later calls. Running prompts is :mod:`.execution`'s; finding the installation is :mod:`.locate`'s. This module
deliberately has no pytest dependency.

Typical use (pytest fixtures in ``tests/host/conftest.py`` do this for you)::

    from comfyui_genesistex.headless.engine import start_host
    host = start_host(workdir)                   # once per process
    result = host.run_prompt({
        "1": {"class_type": "GTexTestTinyCheckpoint", "inputs": {"seed": 0}},
        ...
    })
    image = result.output("8")                    # first output of node "8"
    result.outputs["9"]["images"]                 # SaveImage's UI output
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ..errors import HarnessError, HostLoadError, HostNotFoundError
from . import execution
from .host_api import HostAPI, read_host_api
from .locate import PLUGIN_DIR_NAME, REPO_ROOT, TINY_MODELS_DIR, TINY_MODELS_DIR_NAME, find_comfyui_path, host_version
from .logs import LogCapture
from .options import HostOptions, accelerator_available
from .server_stub import StubServer

#: Core nodes the tests rely on; the host is unusable without them.
REQUIRED_CORE_NODES = (
    "CheckpointLoaderSimple", "CLIPTextEncode", "EmptyLatentImage", "KSampler",
    "VAEDecode", "VAEEncode", "SaveImage", "ControlNetApplyAdvanced",
    "SamplerCustom",
)



# ---------------------------------------------------------------------------- the host


class Host:
    """A ComfyUI engine loaded in this process. Create it with :func:`start_host`."""

    def __init__(self, comfy_path: Path, workdir: Path, input_dir: Path | None = None,
                 output_dir: Path | None = None, options: HostOptions | None = None):
        self.comfy_path = comfy_path
        self.options = options or HostOptions()
        self.version = host_version(comfy_path)
        self.workdir = workdir
        self.input_dir = input_dir or workdir / "input"
        self.output_dir = output_dir or workdir / "output"
        self.temp_dir = workdir / "temp"
        self.user_dir = workdir / "user"
        self.custom_nodes_dir = workdir / "custom_nodes"
        for d in (self.input_dir, self.output_dir, self.temp_dir, self.user_dir, self.custom_nodes_dir):
            d.mkdir(parents=True, exist_ok=True)
        self.server = StubServer()
        self.loaded_packages: dict[str, Path] = {}
        self.builtin_import_failures: list[str] = []
        self.builtin_init_log = ""
        self.progress: list[tuple] = []
        self._executor = None
        self.api: HostAPI
        self._import_comfyui()
        self._init_builtin_nodes()

    # -- start-up ---------------------------------------------------------

    def _import_comfyui(self) -> None:
        path = str(self.comfy_path)
        for name in ("comfy", "nodes", "execution", "folder_paths"):
            mod = sys.modules.get(name)
            if mod is not None:
                origin = Path(getattr(mod, "__file__", "") or "").resolve()
                if self.comfy_path not in origin.parents:
                    raise HostLoadError(f"module {name!r} is already imported from {origin}, not from {path}")
        if path in sys.path:
            sys.path.remove(path)
        sys.path.insert(0, path)

        import torch

        if self.options.threads:
            torch.set_num_threads(int(self.options.threads))

        # Leave comfy.options' argument parsing off: cli_args then parses [],
        # not pytest's argv. Device and precision flags must be set before
        # comfy.model_management is imported (it reads them at import).
        import comfy.options  # noqa: F401
        from comfy.cli_args import args

        flags = self.options.host_flags()
        if not flags["cpu"] and not accelerator_available(torch):
            # ComfyUI itself fails at start-up here ("Found no NVIDIA driver"); the user asked for "a GPU when
            # there is one", so run on the CPU and say so.
            logging.getLogger(__name__).warning("no GPU found (CUDA, ROCm, XPU, MPS): running on the CPU")
            flags["cpu"] = True
        if "comfy.model_management" in sys.modules:
            raise HostLoadError("comfy.model_management is already imported; the host options cannot apply")
        for name, value in flags.items():
            if not hasattr(args, name):
                raise HostLoadError(f"this ComfyUI ({self.version}) has no --{name.replace('_', '-')} option")
            setattr(args, name, value)
        if "cuda_device" in flags:
            # What main.py does with --cuda-device; CUDA must not be initialised yet.
            if torch.cuda.is_initialized():
                raise HostLoadError("CUDA is already initialised in this process; cuda_device cannot apply")
            os.environ["CUDA_VISIBLE_DEVICES"] = str(flags["cuda_device"])
        if hasattr(args, "disable_all_custom_nodes"):
            args.disable_all_custom_nodes = False

        import folder_paths

        folder_paths.set_output_directory(str(self.output_dir))
        folder_paths.set_input_directory(str(self.input_dir))
        folder_paths.set_temp_directory(str(self.temp_dir))
        if hasattr(folder_paths, "set_user_directory"):
            folder_paths.set_user_directory(str(self.user_dir))
        else:
            folder_paths.user_directory = str(self.user_dir)
        # Only our own custom_nodes folder; it is empty while builtins load.
        kind = type(folder_paths.folder_names_and_paths["custom_nodes"][1])
        folder_paths.folder_names_and_paths["custom_nodes"] = ([str(self.custom_nodes_dir)], kind())

        import comfy.model_management as mm

        self.device = mm.get_torch_device()
        if self.options.cpu and getattr(self.device, "type", str(self.device)) != "cpu":
            raise HostLoadError(f"the CPU was asked for, but ComfyUI chose device {self.device}")

        # nodes.py puts <comfyui>/comfy first on sys.path, after which a bare
        # ``import utils`` finds comfy/utils.py. main.py imports the top-level
        # ``utils`` package (newer ComfyUI) before nodes; so do we.
        if (self.comfy_path / "utils" / "__init__.py").is_file():
            importlib.import_module("utils")
            for sub in ("extra_config", "install_util"):
                if (self.comfy_path / "utils" / f"{sub}.py").is_file():
                    importlib.import_module(f"utils.{sub}")

        self.folder_paths = folder_paths
        self.model_management = mm
        self.nodes = importlib.import_module("nodes")
        self.execution = importlib.import_module("execution")
        # Before anything runs: a host too old or too new to drive is refused here, naming its version.
        self.api = read_host_api(self.version, self.execution, self.nodes, args)

        import comfy.utils

        comfy.utils.set_progress_bar_global_hook(
            self.api.progress_hook(self.server, self._record_progress, mm.throw_exception_if_processing_interrupted))
        # Nodes that talk to the UI use PromptServer.instance; give them the stub.
        try:
            server_mod = importlib.import_module("server")
            if getattr(server_mod.PromptServer, "instance", None) is None:
                server_mod.PromptServer.instance = self.server
        except Exception as exc:  # server.py needs aiohttp; not fatal for execution
            logging.getLogger(__name__).warning("could not import ComfyUI's server module: %s", exc)

    def describe(self) -> str:
        """One line: which ComfyUI, on which device, in which dtypes (the host's own choice for an SD1.5-size
        UNet and the VAE, after the precision options)."""
        mm = self.model_management
        try:
            unet = str(mm.unet_dtype(self.device, 860_000_000)).replace("torch.", "")
            vae = str(mm.vae_dtype()).replace("torch.", "")
        except Exception:  # noqa: BLE001 - a description must never stop a run
            unet = vae = "?"
        name = self.version if self.version.startswith("ComfyUI") else f"ComfyUI {self.version}"
        return f"{name} at {self.comfy_path}: device {self.device}, UNet {unet}, VAE {vae}, {self.api.cache.describe()}"

    def _record_progress(self, value, total) -> None:
        self.progress.append((value, total))

    def _init_builtin_nodes(self) -> None:
        """Load ComfyUI's builtin extra nodes (comfy_extras: SamplerCustom, ...)."""
        nodes = self.nodes
        capture = LogCapture()
        with capture.active(exclusive=True):
            failed = self.api.init_builtin_nodes()
        if failed is None:  # March 2024: the failures are only logged
            failed = [line.split("IMPORT FAILED:", 1)[1].strip() for line in capture.lines if "IMPORT FAILED:" in line]
        self.builtin_import_failures = failed
        self.builtin_init_log = capture.text()
        if self.builtin_import_failures:
            # Expected on some hosts (e.g. v0.3.64's audio nodes need torchaudio,
            # which install_host.py leaves out); see host.builtin_init_log.
            logging.getLogger(__name__).info("builtin node files that failed to import: %s",
                                             self.builtin_import_failures)
        missing = [n for n in REQUIRED_CORE_NODES if n not in nodes.NODE_CLASS_MAPPINGS]
        if missing:
            raise HostLoadError(
                f"core nodes missing after init: {missing}; import failures: {self.builtin_import_failures}\n"
                + capture.text()
            )

    # -- custom node packages ----------------------------------------------

    def load_custom_node_package(self, source: Path | str, name: str | None = None) -> Path:
        """Load a custom node package the way ComfyUI does, raising on failure.

        Symlinks ``source`` as ``<custom_nodes>/<name>`` and calls the host's
        ``nodes.load_custom_node`` on it. Loading the same name twice is a
        no-op. Returns the symlink path.
        """
        source = Path(source).resolve()
        name = name or source.name
        if name in self.loaded_packages:
            if self.loaded_packages[name] != source:
                raise HostLoadError(f"a different package is already loaded as {name!r}")
            return self.custom_nodes_dir / name
        if not (source / "__init__.py").is_file():
            raise HostLoadError(f"{source} is not a custom node package (no __init__.py)")
        link = self.custom_nodes_dir / name
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(source, target_is_directory=True)
        before = set(self.nodes.NODE_CLASS_MAPPINGS)
        capture = LogCapture()
        with capture.active(exclusive=True):
            ok = self.api.load_custom_node(str(link))
        if not ok:
            link.unlink()
            raise HostLoadError(f"ComfyUI failed to load custom node package {source} as {name!r}:\n" + capture.text())
        self.loaded_packages[name] = source
        added = sorted(set(self.nodes.NODE_CLASS_MAPPINGS) - before)
        logging.getLogger(__name__).info("loaded %s: %d nodes %s", name, len(added), added)
        return link

    def load_plugin(self) -> Path:
        """Load this repository (GenesisTex) as ``custom_nodes/ComfyUI-GenesisTex``."""
        return self.load_custom_node_package(REPO_ROOT, PLUGIN_DIR_NAME)

    def load_tiny_models(self) -> Path:
        """Load the test-only tiny-model loader nodes (GTexTestTiny*)."""
        return self.load_custom_node_package(TINY_MODELS_DIR, TINY_MODELS_DIR_NAME)

    def set_output_directory(self, path: Path | str) -> Path:
        """Send what output nodes write to ``path`` from now on (created if missing)."""
        path = Path(path).resolve()
        path.mkdir(parents=True, exist_ok=True)
        self.folder_paths.set_output_directory(str(path))
        self.output_dir = path
        return path

    def put_value(self, key: str, value: Any) -> None:
        """Make ``value`` the output of ``GTexTestValue`` nodes whose ``key`` is ``key``.

        Use it to feed exact tensors into a graph (IMAGE batches ``[B,H,W,C]``
        in [0, 1], MASKs, LATENT dicts ...). Needs the tiny-model package.
        """
        cls = self.nodes.NODE_CLASS_MAPPINGS.get("GTexTestValue")
        if cls is None:
            raise HarnessError("GTexTestValue is not loaded (start the host with load_tiny_models=True)")
        cls.REGISTRY[key] = value
        cls.VERSIONS[key] = cls.VERSIONS.get(key, 0) + 1

    @property
    def node_class_mappings(self) -> dict:
        return self.nodes.NODE_CLASS_MAPPINGS

    def has_node(self, class_type: str) -> bool:
        return class_type in self.nodes.NODE_CLASS_MAPPINGS

    # -- running prompts (see .execution) ------------------------------------

    def validate_prompt(self, prompt: dict, prompt_id: str | None = None) -> list[str]:
        """Validate an API-format prompt with the host's own validator.

        Returns the output node ids to execute; raises PromptValidationError.
        The prompt is not modified (a deep copy is validated).
        """
        return execution.validate_prompt(self, prompt, prompt_id)

    def new_executor(self):
        """A fresh ``execution.PromptExecutor`` bound to the stub server."""
        return self.api.new_executor(self.server)

    def executor(self, fresh: bool = True):
        """The executor for the next prompt: a new one when ``fresh`` (or none exists yet), after letting ComfyUI
        forget the models earlier runs loaded (v0.3.64 otherwise keeps every one); else the last one, whose
        cached node outputs serve unchanged nodes, as in the ComfyUI server."""
        if fresh or self._executor is None:
            self.model_management.unload_all_models()
            self._executor = self.new_executor()
        return self._executor

    def run_prompt(
        self,
        prompt: dict,
        *,
        prompt_id: str | None = None,
        outputs: Iterable[str] | None = None,
        extra_data: dict | None = None,
        fresh_executor: bool = True,
        check: bool = True,
        validate: bool = True,
    ) -> execution.PromptResult:
        """Validate and execute an API-format prompt; return a PromptResult.

        - The prompt is deep-copied (the executor writes into it).
        - ``outputs``: output node ids to run (default: all valid outputs).
        - ``fresh_executor``: a new executor (no cached node outputs from
          earlier runs: every node runs; models loaded by earlier runs are
          unloaded first). False reuses one executor, as the ComfyUI server
          does, so unchanged nodes come from its cache.
        - ``check``: raise PromptExecutionError when a node failed (else
          inspect ``result.success``/``result.errors``).
        - ``validate``: False runs ``outputs`` (any nodes, not only output
          nodes) without the host's validator: how a batch worker runs its
          loaders alone, so a reused executor has the models cached.

        Must be called from synchronous code (newer executors use asyncio.run).
        """
        return execution.run_prompt(self, prompt, prompt_id=prompt_id, outputs=outputs, extra_data=extra_data,
                                    fresh_executor=fresh_executor, check=check, validate=validate)

    def unload_models(self) -> None:
        """Drop every model ComfyUI keeps loaded (frees memory between tests)."""
        self.model_management.unload_all_models()
        self.model_management.soft_empty_cache()


# ---------------------------------------------------------------------------- entry point

_HOST: Host | None = None


def start_host(
    workdir: Path | str,
    comfy_path: Path | str | None = None,
    *,
    load_plugin: bool = True,
    load_tiny_models: bool = True,
    input_dir: Path | str | None = None,
    output_dir: Path | str | None = None,
    options: HostOptions | None = None,
) -> Host:
    """Start (once per process) and return the ComfyUI host.

    ``workdir`` receives ComfyUI's input/output/temp/user folders and the
    temporary ``custom_nodes`` folder. ``comfy_path`` defaults to
    :func:`find_comfyui_path`. ``load_plugin``/``load_tiny_models`` load this
    repository and the tiny test models as custom nodes (failures raise
    HostLoadError). ``input_dir``/``output_dir`` replace the workdir's (the
    CLI uses the installation's input folder). ``options``: device, precision and threads
    (:class:`HostOptions`; default: as ComfyUI decides). A later call returns the same host, loading whatever
    packages it asks for that are not loaded yet (its workdir is ignored; other options are an error).
    """
    global _HOST
    path = Path(comfy_path).resolve() if comfy_path is not None else find_comfyui_path()
    if _HOST is None:
        if not (path / "nodes.py").is_file():
            raise HostNotFoundError(f"no ComfyUI at {path}")
        _HOST = Host(path, Path(workdir).resolve(),
                     Path(input_dir).resolve() if input_dir is not None else None,
                     Path(output_dir).resolve() if output_dir is not None else None, options)
    elif _HOST.comfy_path != path:
        raise HarnessError(f"a host from {_HOST.comfy_path} is already running in this process; cannot start {path}")
    elif options is not None and dataclasses.replace(options, threads=_HOST.options.threads) != _HOST.options:
        raise HarnessError(f"the host in this process runs with {_HOST.options}; cannot change to {options}")
    if load_tiny_models:
        _HOST.load_tiny_models()
    if load_plugin:
        _HOST.load_plugin()
    return _HOST

