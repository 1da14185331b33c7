"""How the in-process ComfyUI runs: :class:`HostOptions`, ComfyUI's own device and precision options.

The CLI builds one from its ``--cpu``/``--bf16-unet``/``--lowvram``... flags and :func:`~.host.start_host` sets
them on ``comfy.cli_args.args`` before ComfyUI's model management loads. This module only describes and checks the
choices; it does not import ComfyUI (torch only when asked whether an accelerator exists).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..errors import HarnessError

#: Precision choices and the host's ``comfy.cli_args.args`` flag each one sets.
UNET_PRECISIONS = {"fp16": "fp16_unet", "bf16": "bf16_unet", "fp32": "fp32_unet", "fp8_e4m3fn": "fp8_e4m3fn_unet",
                   "fp8_e5m2": "fp8_e5m2_unet"}
VAE_PRECISIONS = {"fp16": "fp16_vae", "bf16": "bf16_vae", "fp32": "fp32_vae", "cpu": "cpu_vae"}
#: Executor cache choices and the host's flag each sets (v0.3.x; ``main.py`` maps them to a cache type).
CACHE_MODES = {"classic": "cache_classic", "lru": "cache_lru", "none": "cache_none", "ram": "cache_ram"}
#: ``--cache-ram`` without a number (v0.3.75's own default headroom).
DEFAULT_RAM_HEADROOM_GB = 4.0
VRAM_MODES = {"gpu-only": "gpu_only", "highvram": "highvram", "normalvram": "normalvram", "lowvram": "lowvram",
              "novram": "novram"}


@dataclass(frozen=True)
class HostOptions:
    """How the in-process ComfyUI runs: ComfyUI's own command-line options, set before its model management loads.

    Defaults leave every choice to ComfyUI (a GPU when there is one, its precision rules, torch's thread count).

    Attributes:
        cpu: force the CPU (``--cpu``).
        unet_precision: None (the host decides) or a key of :data:`UNET_PRECISIONS` (``--bf16-unet`` ...).
        vae_precision: None or a key of :data:`VAE_PRECISIONS` (``--fp16-vae``, ``--bf16-vae``, ``--fp32-vae``,
            ``--cpu-vae``).
        vram: None or a key of :data:`VRAM_MODES` (``--lowvram``, ``--novram`` ...).
        cuda_device: the CUDA device index ComfyUI may use (``--cuda-device``), or None.
        threads: torch CPU threads; 0 keeps torch's default.
        cache: None (the host's default, classic) or a key of :data:`CACHE_MODES`: the executor's node-output
            cache (``--cache-classic``, ``--cache-lru N``, ``--cache-none``, ``--cache-ram GB``; v0.3.x).
        cache_size: N node results for ``lru``, GB of RAM headroom for ``ram`` (0: the host's default 4 GB).
    """

    cpu: bool = False
    unet_precision: str | None = None
    vae_precision: str | None = None
    vram: str | None = None
    cuda_device: int | None = None
    threads: int = 0
    cache: str | None = None
    cache_size: float = 0

    def host_flags(self) -> dict[str, Any]:
        """The ``comfy.cli_args.args`` attributes to set; raises HarnessError on an unknown choice."""
        flags: dict[str, Any] = {"cpu": bool(self.cpu)}
        for value, table, what in ((self.unet_precision, UNET_PRECISIONS, "unet_precision"),
                                   (self.vae_precision, VAE_PRECISIONS, "vae_precision"),
                                   (self.vram, VRAM_MODES, "vram")):
            if value is None:
                continue
            if value not in table:
                raise HarnessError(f"{what} {value!r} is not one of {sorted(table)}")
            flags[table[value]] = True
        if self.cuda_device is not None:
            if self.cpu:
                raise HarnessError("cuda_device and cpu exclude each other")
            flags["cuda_device"] = int(self.cuda_device)
        if self.threads < 0:
            raise HarnessError(f"threads must be >= 0, got {self.threads}")
        if self.cache is not None:
            if self.cache not in CACHE_MODES:
                raise HarnessError(f"cache {self.cache!r} is not one of {sorted(CACHE_MODES)}")
            flag = CACHE_MODES[self.cache]
            if self.cache == "lru":
                if int(self.cache_size) < 1:
                    raise HarnessError(f"an LRU cache holds at least 1 node result, got {self.cache_size}")
                flags[flag] = int(self.cache_size)
            elif self.cache == "ram":
                if self.cache_size < 0:
                    raise HarnessError(f"the RAM headroom must be >= 0 GB, got {self.cache_size}")
                flags[flag] = float(self.cache_size or DEFAULT_RAM_HEADROOM_GB)
            else:
                flags[flag] = True
        return flags


def accelerator_available(torch) -> bool:
    """Whether torch sees a device ComfyUI could use instead of the CPU."""
    checks = (lambda: torch.cuda.is_available(),
              lambda: torch.backends.mps.is_available(),
              lambda: hasattr(torch, "xpu") and torch.xpu.is_available())
    for check in checks:
        try:
            if check():
                return True
        except Exception:  # noqa: BLE001 - a backend that cannot even be asked is not available
            continue
    return False
