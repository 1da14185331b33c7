"""The ComfyUI engine in this process: a real ComfyUI loaded headless, its nodes, and prompts run through it.

- ``locate``: where the ComfyUI installation and this package's folders are; the installation's version.
- ``options``: ``HostOptions``, ComfyUI's own device and precision options for the engine.
- ``host``: ``start_host`` and the one ``Host`` per process: ComfyUI loaded, its nodes and custom node packages.
- ``execution``: validating and executing API-format prompts in the host; ``PromptResult``.
- ``server_stub``: ``StubServer``, ComfyUI's prompt server as the executors see it, recording their messages.
- ``logs``: collecting ComfyUI's log records and holding back the executor's node-exception records.

Importing this package imports no ComfyUI code: :func:`start_host` does, once per process.
"""

from .execution import CLIENT_ID, PromptResult
from .host import REQUIRED_CORE_NODES, Host, start_host
from .locate import (
    DEFAULT_COMFYUI_PATH,
    ENV_COMFYUI_PATH,
    PLUGIN_DIR_NAME,
    REPO_ROOT,
    TINY_MODELS_DIR,
    TINY_MODELS_DIR_NAME,
    find_comfyui_path,
    host_version,
)
from .logs import errors_held_back
from .options import UNET_PRECISIONS, VAE_PRECISIONS, VRAM_MODES, HostOptions
from .server_stub import StubServer

__all__ = [
    "CLIENT_ID", "DEFAULT_COMFYUI_PATH", "ENV_COMFYUI_PATH", "PLUGIN_DIR_NAME", "REPO_ROOT", "REQUIRED_CORE_NODES",
    "TINY_MODELS_DIR", "TINY_MODELS_DIR_NAME", "UNET_PRECISIONS", "VAE_PRECISIONS", "VRAM_MODES", "Host",
    "HostOptions", "PromptResult", "StubServer", "errors_held_back", "find_comfyui_path", "host_version",
    "start_host",
]
