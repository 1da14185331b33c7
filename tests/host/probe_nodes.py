"""Test-only probe nodes (never part of the installed package): registered into the test host by ``conftest.py``.

- ``GTexTestRecordControlNet``: records each control-model call's hint batch.
- ``GTexTestInterruptAfter``: presses Cancel after a number of model calls.
- ``GTexTestRecordCalls``: records what the UNet receives on every call.
- ``GTexTestSphereVoxel``: a core VOXEL of a ball (hosts with core 3D nodes), the start of a core 3D chain.
- ``GTexTestRecordAttn2``: records the cross-attention context of every call (an ``attn2_patch``), or adds an
  image-prompt attention in every block the way IP-Adapter does (``attn2`` replace patches).
"""

from __future__ import annotations


class GTexTestRecordControlNet:
    """Passes a CONTROL_NET through and records, on every call of its control model, the hint batch and the
    batch size it ran on (``RECORDS[key]``: list of (hint (B, 3, H, W), x batch size)).

    The recording wraps the ``forward`` of this ControlNet's own control model instance (copies made by
    set_cond_hint share it); nothing global is patched.
    """

    RECORDS: dict = {}

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"control_net": ("CONTROL_NET",), "key": ("STRING", {"default": "cnet"})}}

    RETURN_TYPES = ("CONTROL_NET",)
    FUNCTION = "wrap"
    CATEGORY = "GenesisTex/testing"

    @classmethod
    def IS_CHANGED(cls, **kwargs):
        return float("nan")  # always rerun: each run records afresh

    def wrap(self, control_net, key="cnet"):
        records = self.RECORDS.setdefault(key, [])
        records.clear()
        cm = control_net.control_model
        original = getattr(cm, "_gtex_original_forward", None) or cm.forward

        def recording_forward(x, hint, *args, **kwargs):
            records.append((hint.detach().float().cpu().clone(), int(x.shape[0])))
            return original(x, hint, *args, **kwargs)

        cm._gtex_original_forward = original
        cm.forward = recording_forward
        return (control_net,)


class GTexTestInterruptAfter:
    """A MODEL clone whose UNet wrapper asks the host to interrupt after ``calls`` model calls (tests that
    cancelling mid-run works). Uses the host's own interrupt flag, exactly what the Cancel button sets."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"model": ("MODEL",), "calls": ("INT", {"default": 2, "min": 1})}}

    RETURN_TYPES = ("MODEL",)
    FUNCTION = "patch"
    CATEGORY = "GenesisTex/testing"

    @classmethod
    def IS_CHANGED(cls, **kwargs):
        return float("nan")

    def patch(self, model, calls=2):
        state = {"n": 0}

        def wrapper(apply_model, args):
            state["n"] += 1
            if state["n"] >= calls:
                import comfy.model_management

                comfy.model_management.interrupt_current_processing(True)
            return apply_model(args["input"], args["timestep"], **args["c"])

        m = model.clone()
        m.set_model_unet_function_wrapper(wrapper)
        return (m,)


class GTexTestRecordCalls:
    """MODEL -> clone whose UNet wrapper records each call in ``RECORDS[key]`` (after any earlier wrapper)."""

    RECORDS: dict = {}

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"model": ("MODEL",), "key": ("STRING", {"default": "calls"})}}

    RETURN_TYPES = ("MODEL",)
    FUNCTION = "patch"
    CATEGORY = "GenesisTex/testing"

    @classmethod
    def IS_CHANGED(cls, **kwargs):
        return float("nan")

    def patch(self, model, key="calls"):
        records = self.RECORDS.setdefault(key, [])
        records.clear()
        m = model.clone()
        previous = m.model_options.get("model_function_wrapper")

        def wrapper(apply_model, args):
            c = args["c"]
            records.append({"sigma": args["timestep"].detach().float().cpu().clone(),
                            "batch": int(args["input"].shape[0]),
                            "chunks": list(args.get("cond_or_uncond", [])),
                            "control": c.get("control") is not None,
                            "context": tuple(c["c_crossattn"].shape) if "c_crossattn" in c else None,
                            "y": tuple(c["y"].shape) if c.get("y") is not None else None,
                            "input": args["input"].detach().float().cpu().clone()})
            if previous is not None:
                return previous(apply_model, args)
            return apply_model(args["input"], args["timestep"], **args["c"])

        m.set_model_unet_function_wrapper(wrapper)
        return (m,)


class GTexTestSphereVoxel:
    """A core VOXEL (``comfy_extras.nodes_hunyuan3d.VOXEL``, batch of one) holding a ball of occupancy 1 in an
    ``R``-cube of 0: what a 3D generator's VAEDecodeHunyuan3D hands to core VoxelToMesh."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"resolution": ("INT", {"default": 24, "min": 8, "max": 128})}}

    RETURN_TYPES = ("VOXEL",)
    FUNCTION = "make"
    CATEGORY = "GenesisTex/testing"

    def make(self, resolution=24):
        import torch
        from comfy_extras.nodes_hunyuan3d import VOXEL

        r = torch.linspace(-1, 1, resolution)
        z, y, x = torch.meshgrid(r, r, r, indexing="ij")
        ball = ((x**2 + y**2 + z**2) < 0.7**2).float()
        return (VOXEL(ball[None]),)


class GTexTestRecordAttn2:
    """MODEL -> clone with a cross-attention probe; ``RECORDS[key]`` gets one entry per transformer-block call.

    ``mode`` "patch": an ``attn2_patch`` (runs before the block's cross-attention, chains with others) records
    ``{"context": (B, L, C), "chunks": cond_or_uncond}``. ``mode`` "ip-adapter": ``attn2`` replace patches on every
    block, as IP-Adapter installs them: the text attention plus ``weight`` times an attention to 4 fixed "image
    tokens", recording ``{"batch": B, "chunks": ...}``.
    """

    RECORDS: dict = {}

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"model": ("MODEL",), "key": ("STRING", {"default": "attn2"}),
                             "mode": (["patch", "ip-adapter"],),
                             "weight": ("FLOAT", {"default": 1.0, "min": 0.0, "max": 10.0})}}

    RETURN_TYPES = ("MODEL",)
    FUNCTION = "patch"
    CATEGORY = "GenesisTex/testing"

    @classmethod
    def IS_CHANGED(cls, **kwargs):
        return float("nan")

    def patch(self, model, key="attn2", mode="patch", weight=1.0):
        import torch
        from comfy.ldm.modules.attention import optimized_attention

        records = self.RECORDS.setdefault(key, [])
        records.clear()
        m = model.clone()
        if mode == "patch":
            def record(n, context, value, extra_options):
                records.append({"context": context.detach().float().cpu().clone(),
                                "chunks": list(extra_options.get("cond_or_uncond", []))})
                return n, context, value

            m.set_model_attn2_patch(record)
            return (m,)
        tokens: dict = {}

        def image_prompt(q, k, v, extra_options):
            heads = extra_options["n_heads"]
            dim = q.shape[-1]
            if dim not in tokens:
                tokens[dim] = torch.randn(1, 4, dim, generator=torch.Generator().manual_seed(dim))
            img = tokens[dim].to(q).expand(q.shape[0], -1, -1)
            records.append({"batch": int(q.shape[0]), "chunks": list(extra_options.get("cond_or_uncond", []))})
            return optimized_attention(q, k, v, heads) + weight * optimized_attention(q, img, img, heads)

        for block in [("input", i) for i in range(12)] + [("middle", 0)] + [("output", i) for i in range(12)]:
            m.set_model_attn2_replace(image_prompt, *block)
        return (m,)


NODE_CLASS_MAPPINGS = {
    "GTexTestRecordControlNet": GTexTestRecordControlNet,
    "GTexTestInterruptAfter": GTexTestInterruptAfter,
    "GTexTestRecordCalls": GTexTestRecordCalls,
    "GTexTestSphereVoxel": GTexTestSphereVoxel,
    "GTexTestRecordAttn2": GTexTestRecordAttn2,
}


def register(host) -> None:
    """Add the probes to the running host's node table (the executor looks classes up there)."""
    host.node_class_mappings.update(NODE_CLASS_MAPPINGS)
