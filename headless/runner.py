"""What the CLI does: run a workflow headless (with overrides), batches of meshes/prompts, and the demo.

Everything is checked before the engine works: the workflow file (format, node types, inputs), the model files
the loaders name (with the list of what is available), and the mesh. Outputs go only under the chosen output
folder; exports never overwrite; input meshes are copied, never moved or changed.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import re
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import engine, workflow
from . import shipped_workflows as shipped

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
WORKFLOWS_DIR = PACKAGE_ROOT / "workflows"
DEMO_MESH = PACKAGE_ROOT / "examples" / "spot.obj"
TEST_HOST = engine.DEFAULT_COMFYUI_PATH
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
#: Where meshes given on the command line are copied, under the input folder (content-addressed: never clobbers).
STAGED_MESHES = "3d/genesistex_cli"


class RunError(RuntimeError):
    """A command-line run that cannot start or did not finish; the message says what to fix."""


# ---------------------------------------------------------------------------- workflows


def shipped_workflows() -> list[tuple[str, Path, str]]:
    return [(n, WORKFLOWS_DIR / f"{n}.json", v.title) for n, v in shipped.VARIANTS.items()]


def resolve_workflow(name_or_path: str) -> Path:
    """A workflow file path, or the UI file of a shipped workflow (``genesistex_paper_sd15``)."""
    path = Path(name_or_path).expanduser()
    if path.is_file():
        return path
    candidate = WORKFLOWS_DIR / f"{name_or_path}.json"
    if "/" not in name_or_path and candidate.is_file():
        return candidate
    names = ", ".join(n for n, _, _ in shipped_workflows())
    raise RunError(f"workflow not found: {name_or_path} (not a file; shipped workflows are: {names})")


def load_prompt(name_or_path: str, host) -> dict:
    """The API prompt of a workflow file in either format, checked against the host's node definitions."""
    path = resolve_workflow(name_or_path)
    data = workflow.load_json(path)
    specs = workflow.node_specs(host.node_class_mappings)
    if workflow.is_ui_format(data):
        left_out: list[str] = []
        try:
            prompt = workflow.ui_to_api(data, specs, left_out)
        except workflow.WorkflowError as exc:
            raise RunError(f"{path}: {exc}") from None
        for label in left_out:
            sys.stderr.write(f"note: {label} is not in this ComfyUI; left out (it only previews the GLB)\n")
        return prompt
    if not data or not all(isinstance(v, dict) and "class_type" in v for v in data.values()):
        raise RunError(f"{path}: neither a UI workflow (no 'nodes'/'links') nor an API prompt (entries need "
                       "'class_type' and 'inputs'); save it from ComfyUI with Save or Export (API)")
    unknown = sorted({v["class_type"] for v in data.values() if v["class_type"] not in specs})
    if unknown:
        raise RunError(f"{path}: node types {unknown} are not installed in this ComfyUI")
    return data


# ---------------------------------------------------------------------------- progress


class ProgressPrinter:
    """A one-line progress bar on a terminal (a line per node elsewhere): node k of n, and step progress."""

    def __init__(self, stream=None, width: int = 24):
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.prompt: dict = {}
        self.done = 0
        self.label = ""
        self.t0 = time.perf_counter()

    def start(self, prompt: dict, label: str = "") -> None:
        self.prompt, self.done, self.label, self.t0 = prompt, 0, label, time.perf_counter()

    def _node(self, node_id) -> str:
        node = self.prompt.get(str(node_id), {})
        title = node.get("_meta", {}).get("title")
        return title or node.get("class_type", str(node_id))

    def __call__(self, event: str, data) -> None:
        if not isinstance(data, dict):
            return
        total = max(1, len(self.prompt))
        head = f"{self.label + ' ' if self.label else ''}[{min(self.done, total)}/{total}]"
        if event == "executing" and data.get("node") is not None:
            self.done += 1
            head = f"{self.label + ' ' if self.label else ''}[{min(self.done, total)}/{total}]"
            self._write(f"{head} {self._node(data['node'])}", newline=not self.tty)
        elif event == "progress" and self.tty and data.get("max"):
            frac = min(1.0, float(data["value"]) / float(data["max"]))
            bar = "#" * int(frac * self.width) + "-" * (self.width - int(frac * self.width))
            self._write(f"{head} {self._node(data.get('node'))} [{bar}] {data['value']}/{data['max']}")
        elif event == "executing" and data.get("node") is None:
            self._write(f"{head} done in {time.perf_counter() - self.t0:.1f} s", newline=True)

    def _write(self, text: str, newline: bool = False) -> None:
        if self.tty:
            self.stream.write("\r\x1b[2K" + text + ("\n" if newline else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


# ---------------------------------------------------------------------------- the engine


def start_engine(comfy_path: Path, output_dir: Path | None, tiny_models: bool, input_dir: Path | None = None,
                 host_options: engine.HostOptions | None = None):
    """The ComfyUI engine on the installation: its models (and extra_model_paths.yaml), its input folder unless
    ``input_dir`` is given, our plugin as the only custom node package; device and precision as ComfyUI decides
    unless ``host_options`` say otherwise."""
    if not (comfy_path / "nodes.py").is_file():
        raise RunError(f"no ComfyUI at {comfy_path}")
    workdir = Path(tempfile.mkdtemp(prefix="genesistex_run_"))
    host = engine.start_host(workdir, comfy_path, load_plugin=True, load_tiny_models=tiny_models,
                             input_dir=input_dir or comfy_path / "input",
                             output_dir=output_dir or comfy_path / "output", options=host_options)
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
    for nid, folder, name in workflow.model_files_needed(prompt):
        available = host.folder_paths.get_filename_list(folder)
        if name not in available:
            shown = ", ".join(available[:20]) + (" ..." if len(available) > 20 else "") if available else "none"
            flag = "--checkpoint" if folder == "checkpoints" else "--controlnet"
            problems.append(f"node {nid}: {folder} file '{name}' not found in "
                            f"{host.folder_paths.get_folder_paths(folder)}; available: {shown} (pick one with "
                            f"{flag} NAME)")
    if problems:
        raise RunError("missing model files:\n  " + "\n  ".join(problems))


def stage_mesh(host, mesh: str | Path) -> str:
    """The mesh as a path relative to the input folder: used in place when it is inside it, else copied (with an
    OBJ's MTL and textures) into ``input/3d/genesistex_cli/<content hash>/`` (never overwriting anything)."""
    src = Path(mesh).expanduser().resolve()
    if not src.is_file():
        raise RunError(f"mesh file not found: {src}")
    if src.suffix.lower() not in MESH_SUFFIXES:
        raise RunError(f"{src}: unsupported mesh format {src.suffix!r} (use one of {', '.join(MESH_SUFFIXES)})")
    input_dir = Path(host.input_dir).resolve()
    if input_dir in src.parents:
        return src.relative_to(input_dir).as_posix()
    files = [src] + _obj_companions(src)
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.name.encode() + b"\0" + f.read_bytes())
    dest = input_dir / STAGED_MESHES / digest.hexdigest()[:16]
    dest.mkdir(parents=True, exist_ok=True)
    for f in files:
        target = dest / f.relative_to(src.parent) if src.parent in f.parents else dest / f.name
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, target)
    return (dest / src.name).relative_to(input_dir).as_posix()


def _obj_companions(obj: Path) -> list[Path]:
    """The MTL files an OBJ names and the texture files those name (that exist)."""
    if obj.suffix.lower() != ".obj":
        return []
    out = []
    for line in obj.read_text(errors="replace").splitlines():
        if line.startswith("mtllib "):
            mtl = (obj.parent / line[7:].strip()).resolve()
            if mtl.is_file() and mtl not in out:
                out.append(mtl)
                for mline in mtl.read_text(errors="replace").splitlines():
                    parts = mline.strip().split(None, 1)
                    if len(parts) == 2 and parts[0].lower().startswith("map_"):
                        tex = (mtl.parent / parts[1].split()[-1] if " -" in parts[1] else
                               mtl.parent / parts[1].strip()).resolve()
                        if tex.is_file() and tex not in out:
                            out.append(tex)
    return out


def overrides_from_args(args) -> workflow.Overrides:
    return workflow.Overrides(prompt=args.prompt, negative=args.negative, seed=args.seed,
                              checkpoint=args.checkpoint, controlnet=args.controlnet,
                              steps=getattr(args, "steps_all", None), view_size=getattr(args, "view_size_all", None),
                              texture_size=getattr(args, "texture_size_all", None), lora=getattr(args, "lora", None),
                              lora_strength=getattr(args, "lora_strength", 1.0))


def prepare(host, workflow_name: str, overrides: workflow.Overrides, mesh: str | Path | None,
            tiny_models: bool, arch: str | None = None) -> dict:
    """The API prompt to run: loaded, overridden, loaders swapped (tiny models), model files checked, validated
    by the host's own validator. Raises RunError before any work."""
    prompt = load_prompt(workflow_name, host)
    ov = dataclasses.replace(overrides, mesh=stage_mesh(host, mesh)) if mesh is not None else overrides
    try:
        prompt = workflow.apply_overrides(prompt, ov)
    except workflow.WorkflowError as exc:
        raise RunError(str(exc)) from None
    if tiny_models:
        prompt = workflow.swap_loaders(prompt, arch or _guess_arch(prompt))
    else:
        check_model_files(host, prompt)
    try:
        host.validate_prompt(prompt)
    except engine.PromptValidationError as exc:
        raise RunError(f"the workflow does not validate in this ComfyUI:\n{exc}") from None
    return prompt


def _guess_arch(prompt: dict) -> str:
    """The tiny-model architecture for a workflow: SDXL when its checkpoint name says so; the "lite" tiny models
    since workflows render full-size views."""
    names = " ".join(str(n["inputs"].get("ckpt_name", "")) for n in prompt.values()).lower()
    return "sdxl_lite" if "xl" in names else "sd15_lite"


def execute(host, prompt: dict, progress: ProgressPrinter | None, label: str = "", fresh: bool = True):
    """Run a prepared prompt; RunError (naming the failing node) when it did not finish. ``fresh``: no node
    outputs cached from earlier runs (batches pass False so loaded models are reused between items)."""
    if progress is not None:
        progress.start(prompt, label)
        host.server.listeners.append(progress)
    try:
        result = host.run_prompt(prompt, fresh_executor=fresh, check=False)
    finally:
        if progress is not None:
            host.server.listeners.remove(progress)
    if not result.success or result.errors:
        raise RunError(f"the workflow failed: {result.error_summary().strip()}")
    return result


def written_files(host, result) -> list[str]:
    """Absolute paths of what the output nodes wrote (GLBs, saved images) in this run."""
    out = []
    for node in result.outputs.values():
        for key in ("3d", "images"):
            for item in node.get(key, []) or []:
                if isinstance(item, dict) and item.get("type", "output") == "output":
                    out.append(str(Path(host.output_dir) / item.get("subfolder", "") / item["filename"]))
    return out


def run_workflow(comfy_path: Path, workflow_name: str, overrides: workflow.Overrides, mesh=None,
                 output_dir: Path | None = None, tiny_models: bool = False, progress=None,
                 host_options: engine.HostOptions | None = None) -> dict:
    host = start_engine(comfy_path, output_dir, tiny_models, host_options=host_options)
    prompt = prepare(host, workflow_name, overrides, mesh, tiny_models)
    result = execute(host, prompt, progress)
    return {"result": result, "prompt": prompt, "written": written_files(host, result)}


# ---------------------------------------------------------------------------- batches


@dataclass(frozen=True)
class BatchItem:
    mesh: Path
    prompt: str | None = None
    negative: str | None = None
    seed: int | None = None

    @property
    def key(self) -> str:
        """Folder name of the item: the mesh's name plus a hash of everything that defines the item."""
        h = hashlib.sha256(json.dumps([str(self.mesh), self.prompt, self.negative, self.seed]).encode())
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", self.mesh.stem)[:40] or "mesh"
        return f"{stem}-{h.hexdigest()[:8]}"


def batch_items(meshes_dir: str | None, csv_file: str | None) -> list[BatchItem]:
    items = []
    if meshes_dir:
        d = Path(meshes_dir).expanduser()
        if not d.is_dir():
            raise RunError(f"--meshes: {d} is not a folder")
        found = sorted(p for p in d.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
        if not found:
            raise RunError(f"--meshes: no mesh files ({', '.join(MESH_SUFFIXES)}) in {d}")
        items += [BatchItem(p.resolve()) for p in found]
    if csv_file:
        path = Path(csv_file).expanduser()
        if not path.is_file():
            raise RunError(f"--csv: file not found: {path}")
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            cols = [c.strip().lower() for c in (reader.fieldnames or [])]
            if "mesh" not in cols or "prompt" not in cols:
                raise RunError(f"{path}: the header must name the columns mesh,prompt (optional: negative,seed); "
                               f"got {reader.fieldnames}")
            for row_no, row in enumerate(reader, start=2):
                row = {k.strip().lower(): (v or "").strip() for k, v in row.items() if k}
                if not row.get("mesh"):
                    raise RunError(f"{path} line {row_no}: empty mesh")
                mesh = (path.parent / row["mesh"]).resolve()
                if not mesh.is_file():
                    raise RunError(f"{path} line {row_no}: mesh file not found: {mesh}")
                seed = row.get("seed") or None
                try:
                    seed = int(seed) if seed is not None else None
                except ValueError:
                    raise RunError(f"{path} line {row_no}: seed {seed!r} is not an integer") from None
                items.append(BatchItem(mesh, row.get("prompt") or None, row.get("negative") or None, seed))
    keys = [i.key for i in items]
    dupes = sorted({k for k in keys if keys.count(k) > 1})
    if dupes:
        raise RunError(f"the batch lists the same item twice: {dupes}")
    return items


@dataclass
class BatchReport:
    done: list = field(default_factory=list)  # (key, glb)
    skipped: list = field(default_factory=list)  # (key, glb)
    failed: list = field(default_factory=list)  # (key, message)

    def table(self) -> str:
        rows = [("item", "status", "result")]
        rows += [(k, "done", g) for k, g in self.done] + [(k, "skipped (done before)", g) for k, g in self.skipped]
        rows += [(k, "FAILED", m.splitlines()[0][:120]) for k, m in self.failed]
        w = [max(len(r[i]) for r in rows) for i in range(3)]
        lines = [" | ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
        lines.insert(1, "-+-".join("-" * x for x in w))
        lines.append(f"{len(self.done)} done, {len(self.skipped)} skipped, {len(self.failed)} failed")
        return "\n".join(lines)


DONE_FILE = "genesistex_done.json"
ERROR_FILE = "genesistex_error.txt"


def run_batch(comfy_path: Path, workflow_name: str, items: list[BatchItem], overrides: workflow.Overrides,
              output_dir: Path, tiny_models: bool = False, progress=None,
              host_options: engine.HostOptions | None = None) -> BatchReport:
    """Run every item into ``output_dir/<item key>/``. An item with a done marker is skipped; a failing item is
    recorded (``genesistex_error.txt``) and the batch goes on; finished items are never touched again."""
    output_dir = Path(output_dir).resolve()
    host = start_engine(comfy_path, output_dir, tiny_models, host_options=host_options)
    prompt0 = load_prompt(workflow_name, host)  # a bad workflow fails the batch before any item runs
    if not tiny_models:
        check_model_files(host, workflow.apply_overrides(prompt0, workflow.Overrides(
            checkpoint=overrides.checkpoint, controlnet=overrides.controlnet)))
    report = BatchReport()
    for k, item in enumerate(items, start=1):
        item_dir = output_dir / item.key
        marker = item_dir / DONE_FILE
        if marker.is_file():
            report.skipped.append((item.key, json.loads(marker.read_text()).get("glb", "")))
            continue
        ov = workflow.Overrides(prompt=item.prompt if item.prompt is not None else overrides.prompt,
                                negative=item.negative if item.negative is not None else overrides.negative,
                                seed=item.seed if item.seed is not None else overrides.seed,
                                checkpoint=overrides.checkpoint, controlnet=overrides.controlnet)
        try:
            host.set_output_directory(item_dir)
            prompt = prepare(host, workflow_name, ov, item.mesh, tiny_models)
            result = execute(host, prompt, progress, label=f"item {k}/{len(items)} {item.key}", fresh=False)
            files = written_files(host, result)
            glb = next((f for f in files if f.endswith(".glb")), "")
            tmp = marker.with_suffix(".tmp")
            tmp.write_text(json.dumps({"mesh": str(item.mesh), "prompt": item.prompt, "negative": item.negative,
                                       "seed": item.seed, "glb": glb, "files": files,
                                       "finished": time.strftime("%Y-%m-%d %H:%M:%S")}, indent=2))
            tmp.replace(marker)  # the marker appears only complete
            (item_dir / ERROR_FILE).unlink(missing_ok=True)
            report.done.append((item.key, glb))
        except (RunError, workflow.WorkflowError, engine.HarnessError) as exc:
            item_dir.mkdir(parents=True, exist_ok=True)
            (item_dir / ERROR_FILE).write_text(f"{item}\n{exc}\n")
            report.failed.append((item.key, str(exc)))
    return report


# ---------------------------------------------------------------------------- demo


def turntable_views(mesh, texture=None, views: int = 8, size: int = 256, elevation: float = 15.0):
    """(views, size, size, 3) renders of ``mesh`` (its own texture unless ``texture``) from evenly spaced azimuths,
    white background (our renderer)."""
    from ..gtex_core import cameras as gcam
    from ..gtex_core import render as grender

    cams = gcam.make_camera_set([(elevation, i * 360.0 / views) for i in range(views)], size, size,
                                name="turntable")
    return grender.render_view_maps(mesh, cams, texture, 1.0).color


def turntable(glb_path: Path, out_png: Path, views: int = 8, size: int = 256, elevation: float = 15.0) -> Path:
    """A PNG strip of the exported GLB rendered from ``views`` azimuths (our renderer, the GLB's own texture)."""
    import torch

    from ..gtex_core import export as gexport
    from ..gtex_core import mesh as gmesh

    strip = torch.cat(list(turntable_views(gmesh.load_mesh(str(glb_path)), None, views, size, elevation)), dim=1)
    with open(out_png, "xb") as fh:  # never overwrite
        fh.write(gexport.texture_to_png(strip))
    return out_png


def run_demo(comfy_path: Path, output_dir: Path, workflow_name: str = "genesistex_paper_sd15", mesh=None,
             progress=None, host_options: engine.HostOptions | None = None) -> dict:
    """The shipped workflow on the bundled mesh with tiny random-weight models, in a private input folder.
    Returns {"glb", "turntable", "texture"} paths."""
    if workflow_name not in shipped.VARIANTS:
        raise RunError(f"demo runs a shipped workflow: one of {list(shipped.VARIANTS)}")
    variant = shipped.VARIANTS[workflow_name]
    output_dir = Path(output_dir).resolve()
    input_dir = Path(tempfile.mkdtemp(prefix="genesistex_demo_input_"))
    host = start_engine(comfy_path, output_dir, tiny_models=True, input_dir=input_dir, host_options=host_options)
    prompt = prepare(host, workflow_name, workflow.Overrides(), mesh or DEMO_MESH, tiny_models=True,
                     arch=variant.arch)
    result = execute(host, prompt, progress, label="demo")
    files = written_files(host, result)
    glb = next(f for f in files if f.endswith(".glb"))
    texture = next((f for f in files if f.endswith(".png")), "")
    strip = turntable(Path(glb), Path(glb).with_name(Path(glb).stem.rstrip("_") + "_turntable.png"))
    return {"glb": glb, "turntable": str(strip), "texture": texture, "result": result}
