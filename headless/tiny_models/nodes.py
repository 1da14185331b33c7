"""The tiny-model package's node classes and ``NODE_CLASS_MAPPINGS`` (V1 API), re-exported by ``__init__.py``.

- ``GTexTestTinyCheckpoint`` (like CheckpointLoaderSimple) -> MODEL, CLIP, VAE, and ``GTexTestTinyControlNet``
  (like ControlNetLoader) -> CONTROL_NET: the models of :mod:`.models` (and, for "sd3" / "flux", the
  transformers of :mod:`.flow_models` with the tiny CLIP), from a seed and an architecture.
- ``GTexTestValue`` outputs a Python object the caller registered (any type; ``Host.put_value`` fills it), and
  ``GTexTestSink`` is an output node taking anything (graphs must end in one); the tests and benchmarks use both.
- ``GTexTestRecordModel`` (MODEL -> MODEL): a clone that records each call of its diffusion model (batch,
  latent height, width) under a tag, in front of whatever wrapper the model had (the tests read ``RECORDS``).
- ``Preview3D``: :mod:`.preview3d`'s stand-in, only on hosts without their own.

These nodes build or pass values; they never read or write files.
"""

from __future__ import annotations

from .models import ARCHS, build_clip, build_controlnet, build_model, build_vae
from .preview3d import register_preview3d_stand_in

#: The flow-matching transformers (:mod:`.flow_models`; on hosts that have their classes).
FLOW_ARCHS = ("sd3", "flux", "qwen")
_SEED = ("INT", {"default": 0, "min": 0, "max": 2**31 - 1})
_ARCH = (list(ARCHS) + list(FLOW_ARCHS), {"default": "sd15"})


class GTexTestTinyCheckpoint:
    """Tiny random-weight checkpoint (MODEL, CLIP, VAE), like CheckpointLoaderSimple."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"seed": _SEED, "arch": _ARCH}}

    RETURN_TYPES = ("MODEL", "CLIP", "VAE")
    FUNCTION = "load"
    CATEGORY = "GenesisTex/testing"

    def load(self, seed=0, arch="sd15"):
        # Independent seeds per component, all derived from ``seed``.
        if arch in FLOW_ARCHS:  # imported here: the host's flow classes exist only on current ComfyUI
            from .flow_models import build_flow_model, build_flow_vae

            return (build_flow_model(seed, arch), build_clip(seed + 1), build_flow_vae(seed + 2, arch))
        return (build_model(seed, arch), build_clip(seed + 1), build_vae(seed + 2, lite=arch.endswith("_lite")))


class GTexTestTinyControlNet:
    """Tiny random-weight ControlNet (e.g. stands in for a depth ControlNet)."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"seed": _SEED, "arch": _ARCH}}

    RETURN_TYPES = ("CONTROL_NET",)
    FUNCTION = "load"
    CATEGORY = "GenesisTex/testing"

    def load(self, seed=0, arch="sd15"):
        if arch in FLOW_ARCHS:
            from .flow_models import build_flow_controlnet

            return (build_flow_controlnet(seed, arch),)
        return (build_controlnet(seed, arch),)


class AnyType(str):
    """A type string that matches every other type in ComfyUI's validation.

    Both hosts compare types with ``received != expected``; this subclass's
    ``__ne__`` takes priority and always says "equal".
    """

    def __ne__(self, other):
        return False

    __hash__ = str.__hash__


ANY = AnyType("*")


class GTexTestValue:
    """Outputs a Python object that the test put in ``REGISTRY[key]``.

    Lets a graph take exact tensors (IMAGE batches, MASKs, LATENT dicts, ...)
    from the test; the harness's ``Host.put_value`` fills the registry.
    """

    REGISTRY: dict = {}
    VERSIONS: dict = {}

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"key": ("STRING", {"default": "value"})}}

    RETURN_TYPES = (ANY,)
    RETURN_NAMES = ("value",)
    FUNCTION = "get"
    CATEGORY = "GenesisTex/testing"

    @classmethod
    def IS_CHANGED(cls, key="value", **kwargs):
        return cls.VERSIONS.get(key, 0)

    def get(self, key="value"):
        if key not in self.REGISTRY:
            raise KeyError(f"GTexTestValue: no value registered under {key!r} (use host.put_value)")
        return (self.REGISTRY[key],)


class GTexTestSink:
    """An output node that accepts anything, so a graph can end at any node."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"value": (ANY,)}}

    RETURN_TYPES = ()
    FUNCTION = "consume"
    OUTPUT_NODE = True
    CATEGORY = "GenesisTex/testing"

    def consume(self, value=None):
        return {}


class GTexTestRecordModel:
    """A recorder in front of a model: every call of its diffusion model appends (batch, latent height, latent
    width) to ``RECORDS[tag]``; the calls themselves go on unchanged (through the model's own wrapper, if any)."""

    RECORDS: dict[str, list] = {}

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"model": ("MODEL",), "tag": ("STRING", {"default": "model"})}}

    RETURN_TYPES = ("MODEL",)
    FUNCTION = "record"
    CATEGORY = "GenesisTex/testing"

    @classmethod
    def IS_CHANGED(cls, model, tag):
        return float("nan")  # never cached: a rerun records again

    def record(self, model, tag):
        calls = self.RECORDS.setdefault(tag, [])
        previous = model.model_options.get("model_function_wrapper")
        m = model.clone()

        def wrapper(apply_model, args):
            x = args["input"]
            calls.append((int(x.shape[0]), int(x.shape[-2]), int(x.shape[-1])))
            if previous is not None:
                return previous(apply_model, args)
            return apply_model(args["input"], args["timestep"], **args["c"])

        m.set_model_unet_function_wrapper(wrapper)
        return (m,)


NODE_CLASS_MAPPINGS = {
    "GTexTestTinyCheckpoint": GTexTestTinyCheckpoint,
    "GTexTestRecordModel": GTexTestRecordModel,
    "GTexTestTinyControlNet": GTexTestTinyControlNet,
    "GTexTestValue": GTexTestValue,
    "GTexTestSink": GTexTestSink,
}
NODE_DISPLAY_NAME_MAPPINGS = {
    "GTexTestTinyCheckpoint": "GTex Test: Tiny Checkpoint",
    "GTexTestRecordModel": "GTex Test: Record Model Calls",
    "GTexTestTinyControlNet": "GTex Test: Tiny ControlNet",
    "GTexTestValue": "GTex Test: Value",
    "GTexTestSink": "GTex Test: Sink",
}
register_preview3d_stand_in(NODE_CLASS_MAPPINGS, NODE_DISPLAY_NAME_MAPPINGS)
