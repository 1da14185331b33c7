"""What a finished batch left in its output folder, checked the same way for every batch route (in this process,
``--server``, ``--ray``)."""

from __future__ import annotations

import json
from pathlib import Path

from comfyui_genesistex.headless.runs import DONE_FILE, PARTIAL_SUFFIX


def done_records(out_dir: Path) -> dict[str, dict]:
    """Item key -> its done marker, for every finished item."""
    return {p.parent.name: json.loads(p.read_text()) for p in Path(out_dir).glob(f"*/{DONE_FILE}")}


def assert_complete(out_dir: Path, n: int) -> dict[str, dict]:
    """n finished items, each folder once and whole (one GLB, the files its marker names, a texture among them),
    nothing unfinished and nothing set aside by a second publish."""
    done = done_records(out_dir)
    assert len(done) == n
    assert not list(Path(out_dir).glob(f"*{PARTIAL_SUFFIX}"))
    assert not list(Path(out_dir).glob("*.before-*"))
    for key, record in done.items():
        glbs = list((Path(out_dir) / key).rglob("*.glb"))
        assert len(glbs) == 1 and glbs[0].read_bytes()[:4] == b"glTF", key
        assert Path(record["glb"]) == glbs[0]
        assert all(Path(f).is_file() for f in record["files"]) and any(f.endswith(".png") for f in record["files"])
    return done
