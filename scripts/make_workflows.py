"""Write the shipped workflows (UI format + API twin) into workflows/ from headless/shipped_workflows.py.

    python scripts/make_workflows.py            # uses $GTEX_COMFYUI_PATH or .host/comfyui
    python scripts/make_workflows.py --check    # exit 1 when the files differ from what would be written

The node definitions (widget lists, sockets) come from the host's loaded nodes, so the files always match the code;
each UI workflow is also checked against them (``workflow.check_ui_workflow``, the frontend's view) before it is
written, so a builder bug never reaches a shipped file.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from comfyui_genesistex.headless import shipped_workflows, workflow
from comfyui_genesistex.headless.host import HostOptions, start_host

OUT = Path(__file__).resolve().parents[1] / "workflows"


def render_all(host) -> dict[str, str]:
    specs = workflow.node_specs(host.node_class_mappings)
    files = {}
    for name, (ui, api) in shipped_workflows.build_all(specs).items():
        problems = workflow.check_ui_workflow(ui, specs, machine_lists=shipped_workflows.MACHINE_LISTS)
        if problems:
            raise SystemExit(f"{name}: the built workflow disagrees with the node definitions:\n  "
                             + "\n  ".join(problems))
        files[f"{name}.json"] = json.dumps(ui, indent=2) + "\n"
        files[f"{name}.api.json"] = json.dumps(api, indent=2) + "\n"
    return files


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="only compare with the files in workflows/")
    args = parser.parse_args(argv)
    host = start_host(tempfile.mkdtemp(prefix="gtex_make_workflows_"), load_plugin=True, load_tiny_models=True,
                      options=HostOptions(cpu=True))
    files = render_all(host)
    stale = [n for n, text in files.items() if not (OUT / n).is_file() or (OUT / n).read_text() != text]
    if args.check:
        for n in stale:
            print(f"out of date: workflows/{n}")
        return 1 if stale else 0
    for n in stale:
        (OUT / n).write_text(files[n])
        print(f"wrote workflows/{n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
