"""The material maps beside the base colour written into the user's document: metallic-roughness, occlusion, normal,
emissive.

Each map given is added as an image and texture of its own (texture coordinate set 0, the painted layout; the
base colour's sampler) and set on the painted materials, replacing what they had for that channel; a channel not
given keeps the file's own map. glTF's packing: metallic-roughness holds roughness in G and metallic in B; given
with an occlusion map, the occlusion goes into its R and both channels name the one texture (an "ORM" image).
Factors are made neutral where a map is given (metallic and roughness 1, emissive 1), since glTF multiplies them.
"""

from __future__ import annotations

import io

import numpy as np

#: The channels :func:`add_maps` writes, in the order they are written.
CHANNELS = ("metallic_roughness", "occlusion", "normal", "emissive")


def png_bytes(image, alpha: np.ndarray | None = None) -> bytes:
    """PNG bytes of a (H, W, 3) float tensor in [0, 1] or uint8 array, with ``alpha`` resized onto it."""
    from PIL import Image

    if isinstance(image, np.ndarray) and image.dtype == np.uint8:
        rgb = np.ascontiguousarray(image[..., :3])
    else:
        rgb = (image.detach().cpu().float().clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
    img = Image.fromarray(rgb, "RGB")
    if alpha is not None:
        img.putalpha(Image.fromarray(alpha, "L").resize(img.size, Image.Resampling.BILINEAR))
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def _uint8(image) -> np.ndarray:
    if isinstance(image, np.ndarray) and image.dtype == np.uint8:
        return image[..., :3]
    return (image.detach().cpu().float().clamp(0, 1).numpy()[..., :3] * 255.0 + 0.5).astype(np.uint8)


def packed(maps: dict) -> dict:
    """``maps`` with an occlusion map packed into the R channel of the metallic-roughness one when both are given
    (``"orm"``: the one image both channels name), as uint8 arrays."""
    out = {k: _uint8(v) for k, v in maps.items() if v is not None}
    if "metallic_roughness" in out and "occlusion" in out:
        mr, ao = out.pop("metallic_roughness"), out.pop("occlusion")
        if ao.shape[:2] != mr.shape[:2]:
            from PIL import Image

            ao = np.asarray(Image.fromarray(ao).resize((mr.shape[1], mr.shape[0]), Image.Resampling.BILINEAR))
        orm = mr.copy()
        orm[..., 0] = ao[..., 0]
        out["orm"] = orm
    return out


def add_maps(doc: dict, binary: bytes, members: list[int], maps: dict, sampler: int | None) -> bytes:
    """The maps (channel -> (H, W, 3) image; see :func:`packed`) added to ``doc`` as images and textures and set on
    the materials ``members``; ``doc`` changes in place. Returns the grown buffer."""
    grown = bytearray(binary)
    views = doc.setdefault("bufferViews", [])
    images = doc.setdefault("images", [])
    textures = doc.setdefault("textures", [])
    materials = doc["materials"]
    for channel, image in packed(maps).items():
        data = png_bytes(image)
        grown += b"\0" * (-len(grown) % 16)
        views.append({"buffer": 0, "byteOffset": len(grown), "byteLength": len(data)})
        grown += data
        images.append({"name": f"GenesisTex {channel.replace('_', ' ')}", "bufferView": len(views) - 1,
                       "mimeType": "image/png"})
        textures.append({"source": len(images) - 1, **({"sampler": sampler} if sampler is not None else {})})
        index = len(textures) - 1
        for m in members:
            _set(materials[m], channel, index)
    return bytes(grown)


def _set(material: dict, channel: str, index: int) -> None:
    """Point ``material``'s ``channel`` at texture ``index`` (set 0), its factor made neutral; a normal map's
    scale and an occlusion map's strength are kept."""
    pbr = material.setdefault("pbrMetallicRoughness", {})
    if channel in ("metallic_roughness", "orm"):
        pbr["metallicRoughnessTexture"] = {"index": index, "texCoord": 0}
        pbr["metallicFactor"], pbr["roughnessFactor"] = 1.0, 1.0
    for kind, key, kept in (("occlusion", "occlusionTexture", "strength"), ("normal", "normalTexture", "scale")):
        if channel == kind or (channel == "orm" and kind == "occlusion"):
            old = material.get(key)
            info: dict = {"index": index, "texCoord": 0}
            if isinstance(old, dict) and kept in old:
                info[kept] = old[kept]
            material[key] = info
    if channel == "emissive":
        material["emissiveTexture"] = {"index": index, "texCoord": 0}
        material["emissiveFactor"] = [1.0, 1.0, 1.0]
