"""The base-colour textures a mesh file brings: found on its materials, bounded in size, shared across its parts.

trimesh decodes a material's image lazily; :func:`bound_textures` downscales a large one before anything decodes it
at full size and leaves out one that cannot be decoded, and :func:`unread_images` tells when a glTF declared images
of which none could be read (trimesh drops those without a word). :func:`shared_uv_space` decides whether several
parts keep the file's UVs: only when they share one UV space (:mod:`.tiles` keeps one texture per material, and
the UVs of a file where only some parts have them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Largest side of a file's texture kept as it is (the largest texture GenesisTex paints); larger ones are
#: downscaled by a whole factor while the image is still compressed in memory or 8-bit, never as float32 (a
#: 445 KB GLB holding a 12000² PNG peaked at 4.4 GB when it was read at full size).
MAX_TEXTURE_SIDE = 8192
#: Why the file's UVs are not kept when it has none (no note is needed then).
NO_UVS = "the file has no UVs"
#: Why several parts' UVs are not one UV space: each material has its own image (:mod:`.tiles` lays them out).
DIFFERENT_TEXTURES = "the objects use different textures, each with its own UV space"


@dataclass(frozen=True)
class TextureChange:
    """A file's texture that was not kept as it is.

    Attributes:
        size: (width, height) in the file.
        reduced: (width, height) after downscaling, or None when the texture was left out.
        error: why it was left out (the decoder's exception type), "" when downscaled.
    """

    size: tuple[int, int]
    reduced: tuple[int, int] | None
    error: str = ""


def material_image(visual):
    """The PIL base-colour image of a trimesh visual's material, or None (also for trimesh's placeholder)."""
    mat = getattr(visual, "material", None)
    if mat is None:
        return None
    img = getattr(mat, "baseColorTexture", None)
    if img is None:
        img = getattr(mat, "image", None)
    # trimesh invents a 2x2 single-colour image for OBJs without a material (trimesh.visual.material.empty_material);
    # that placeholder is not the file's texture.
    if img is not None and hasattr(img, "size") and max(img.size) <= 2:
        return None
    return img


def bound_textures(geometries) -> list[TextureChange]:
    """Bound the texture of every geometry (:func:`_bound_material_image`); call it before anything decodes the
    images (trimesh's dump copies them). Returns what was downscaled or left out."""
    changes: list[TextureChange] = []
    for geom in geometries:
        _bound_material_image(getattr(geom, "visual", None), changes)
    return changes


def _bound_material_image(visual, changes: list[TextureChange]) -> None:
    """Downscale the (lazily decoded) PIL image of ``visual``'s material to at most MAX_TEXTURE_SIDE per side; an
    image that cannot be decoded is left out. Either is appended to ``changes``."""
    mat = getattr(visual, "material", None)
    if mat is None:
        return
    for attr in ("baseColorTexture", "image"):
        img = getattr(mat, attr, None)
        if img is None or not hasattr(img, "size") or not hasattr(img, "reduce"):
            continue
        w, h = img.size
        factor = math.ceil(max(w, h) / MAX_TEXTURE_SIDE)
        if factor <= 1:
            continue
        try:
            if hasattr(img, "draft"):  # JPEG decodes at 1/2, 1/4, 1/8 directly (no full-size pixels)
                img.draft("RGB", (math.ceil(w / factor), math.ceil(h / factor)))
            fw, fh = img.size
            small = img.reduce(max(1, math.ceil(max(fw, fh) / MAX_TEXTURE_SIDE)))
        except Exception as exc:  # PIL raises many types (bombs, truncated data): the texture is left out
            setattr(mat, attr, None)
            changes.append(TextureChange((w, h), None, type(exc).__name__))
            continue
        setattr(mat, attr, small)
        changes.append(TextureChange((w, h), (small.size[0], small.size[1])))


def unread_images(path: str, ext: str, geometries) -> int:
    """How many base-colour images the file declares when none of ``geometries`` kept one, else 0: trimesh drops an
    image PIL refuses to open (decompression-bomb limit, damaged data) without a word."""
    declared = _declared_gltf_images(path, ext)
    if declared and not any(material_image(getattr(g, "visual", None)) is not None for g in geometries):
        return declared
    return 0


def _declared_gltf_images(path: str, ext: str) -> int:
    """How many images a .glb/.gltf file's materials use as base colour (0 for other formats or unreadable JSON)."""
    import json
    import struct

    try:
        if ext == ".glb":
            with open(path, "rb") as fh:
                head = fh.read(20)
                length = struct.unpack("<I", head[12:16])[0]
                doc = json.loads(fh.read(length)) if head[16:20] == b"JSON" else {}
        elif ext == ".gltf":
            with open(path, "rb") as fh:
                doc = json.loads(fh.read())
        else:
            return 0
        if not isinstance(doc, dict):
            return 0
        textures = doc.get("textures") or []
        sources = set()
        for mat in doc.get("materials") or []:
            ref = ((mat or {}).get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {}
            idx = ref.get("index")
            if isinstance(idx, int) and 0 <= idx < len(textures) and "source" in (textures[idx] or {}):
                sources.add(textures[idx]["source"])
        return len(sources)
    except (OSError, ValueError, TypeError, AttributeError, struct.error):
        return 0


def visual_uvs(visual):
    """The per-vertex UVs of a trimesh visual (a texture visual's ``uv``), or None."""
    return getattr(visual, "uv", None) if getattr(visual, "kind", None) == "texture" else None


def _same_image(a, b) -> bool:
    if a is b:
        return True
    if a is None or b is None or getattr(a, "size", None) != getattr(b, "size", None):
        return False
    return a.convert("RGB").tobytes() == b.convert("RGB").tobytes()


def shared_uv_space(meshes) -> tuple[np.ndarray | None, object, str]:
    """The concatenated (sum V_p, 2) UVs and the one base-colour image of ``meshes`` when they share one UV space
    (every part has UVs, and all use one image or none), else (None, None, why not)."""
    uvs, images = [], []
    if not any(visual_uvs(m.visual) is not None for m in meshes):
        return None, None, NO_UVS
    for m in meshes:
        uv = visual_uvs(m.visual)
        if uv is None or len(uv) != len(m.vertices):
            return None, None, "some objects have no UVs"
        uvs.append(np.asarray(uv, dtype=np.float64))
        images.append(material_image(m.visual))
    first = images[0]
    if any(not _same_image(first, img) for img in images[1:]):
        return None, None, DIFFERENT_TEXTURES
    return np.concatenate(uvs), first, ""


def part_colour(visual) -> np.ndarray:
    """(3,) the colour in [0, 1] a part without UVs shows, as a base-colour texture stores it (sRGB): its glTF
    material's base colour factor (linear, so encoded), its OBJ material's diffuse colour or its vertex colours'
    main colour (both stored as they are shown); white (glTF's default factor) when it gives none."""
    mat = getattr(visual, "material", None)
    factor = getattr(mat, "baseColorFactor", None)
    if factor is not None and np.size(factor) >= 3:
        return _linear_to_srgb(_unit(factor))
    for value in (getattr(mat, "diffuse", None),
                  getattr(visual, "main_color", None) if getattr(visual, "kind", None) in ("vertex", "face") else None):
        if value is not None and np.size(value) >= 3:
            return _unit(value)
    return np.ones(3)


def _unit(value) -> np.ndarray:
    """The first three channels of a colour in [0, 1] (trimesh keeps them as uint8 0..255)."""
    rgb = np.asarray(value, dtype=np.float64).reshape(-1)[:3]
    return np.clip(rgb / 255.0 if np.asarray(value).dtype == np.uint8 or rgb.max() > 1.0 else rgb, 0.0, 1.0)


def _linear_to_srgb(rgb: np.ndarray) -> np.ndarray:
    """The sRGB encoding of linear values in [0, 1] (glTF's base colour factor is linear, its texture sRGB)."""
    return np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
