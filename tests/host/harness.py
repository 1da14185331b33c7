"""The host tests' harness: the package's headless engine (``comfyui_genesistex.headless.engine``)."""

from comfyui_genesistex.headless.engine import *  # noqa: F401,F403
from comfyui_genesistex.headless.engine import (  # noqa: F401  (names tests use that * does not export)
    CLIENT_ID,
    DEFAULT_COMFYUI_PATH,
    ENV_COMFYUI_PATH,
    REPO_ROOT,
    TINY_MODELS_DIR,
)
