#!/usr/bin/env python
"""Check what the Comfy Registry checks before it publishes a node pack (``comfy node publish``), offline.

    python scripts/check_registry.py            # exit 1 and list the problems, or print "registry check: ok"
    python scripts/check_registry.py --publish  # also require the addresses only the publisher can give

- ``pyproject.toml``: ``[project]`` name (the node id: under 100 characters; letters, digits, ``-``, ``_``, ``.``;
  no two special characters in a row; starts with a letter; and, as the Registry asks, no "ComfyUI" in it),
  a three-number version, a description, a licence, ``[project.urls]`` Repository (required to publish), Issues
  and Documentation as https addresses; ``[tool.comfy]`` PublisherId, DisplayName, an https Icon (when it points
  into this repository's raw files, the file must exist here); the addresses are the publisher's to give, so
  they are required only with ``--publish``; ``requires-comfyui`` a valid version specifier;
  classifiers naming the operating system and the accelerator.
- The Registry's code scan: ruff with the rules it runs (``S102`` exec, ``S307`` eval, ``E702`` several statements
  on one line) over the files it publishes (everything but what ``.comfyignore`` leaves out).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REGISTRY_RUFF_RULES = "S102,S307,E702"
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9]*(?:[-_.][A-Za-z0-9]+)*$")
_VERSION = re.compile(r"^\d+\.\d+\.\d+$")
_PUBLISHER = re.compile(r"^[a-z][a-z0-9-]*$")
_RAW_PREFIX = "https://raw.githubusercontent.com/"


#: The addresses only a publisher can give (of a repository they own): optional until ``--publish``.
PUBLISHER_ADDRESSES = ("[project.urls] Repository", "[project.urls] Issues", "[project.urls] Documentation",
                       "[tool.comfy] Icon")


def metadata_problems(pyproject: dict, repo: Path = REPO, publishing: bool = False) -> list[str]:
    """What the Registry would refuse or warn about in a parsed ``pyproject.toml``; empty when it is fine. The
    addresses of :data:`PUBLISHER_ADDRESSES` may be absent unless ``publishing`` (given, they are checked)."""
    from packaging.specifiers import InvalidSpecifier, SpecifierSet

    out = []
    project = pyproject.get("project") or {}
    name = str(project.get("name", ""))
    if not name:
        out.append("[project] name is missing (it is the node id users install by)")
    else:
        if len(name) >= 100:
            out.append(f"[project] name {name!r} must be shorter than 100 characters")
        if not _NAME.match(name):
            out.append(f"[project] name {name!r} may hold letters, digits and single '-', '_' or '.', and must "
                       "start with a letter")
        if "comfyui" in name.lower():
            out.append(f"[project] name {name!r} should not contain 'ComfyUI' (every pack is for ComfyUI)")
    if not _VERSION.match(str(project.get("version", ""))):
        out.append(f"[project] version {project.get('version')!r} must be X.Y.Z")
    if not project.get("description"):
        out.append("[project] description is missing")
    if not project.get("license"):
        out.append("[project] license is missing")
    urls = project.get("urls") or {}
    for key in ("Repository", "Issues", "Documentation"):
        url = urls.get(key)
        if not url and not publishing:
            continue
        if not url:
            out.append(f"[project.urls] {key} is missing" + (" (the Registry requires it)" if key == "Repository"
                                                              else ""))
        elif not str(url).startswith("https://"):
            out.append(f"[project.urls] {key} must be an https address, got {url!r}")
    classifiers = project.get("classifiers") or []
    if not any(c.startswith("Operating System ::") for c in classifiers):
        out.append("[project] classifiers name no operating system (e.g. 'Operating System :: OS Independent')")
    if not any(c.startswith("Environment :: GPU") for c in classifiers):
        out.append("[project] classifiers name no accelerator (e.g. 'Environment :: GPU :: NVIDIA CUDA')")

    comfy = (pyproject.get("tool") or {}).get("comfy") or {}
    if not _PUBLISHER.match(str(comfy.get("PublisherId", ""))):
        out.append(f"[tool.comfy] PublisherId {comfy.get('PublisherId')!r} must be a lowercase registry publisher id")
    if not comfy.get("DisplayName"):
        out.append("[tool.comfy] DisplayName is missing")
    icon = str(comfy.get("Icon", ""))
    if not icon and not publishing:
        pass
    elif not icon.startswith("https://"):
        out.append(f"[tool.comfy] Icon must be an https address of a square image, got {icon!r}")
    else:
        repo_url = str(urls.get("Repository", "")).rstrip("/")
        repo_raw = _RAW_PREFIX + repo_url.removeprefix("https://github.com/") + "/"
        if repo_url.startswith("https://github.com/") and icon.startswith(repo_raw):
            local = repo / icon[len(repo_raw):].split("/", 1)[-1]  # past the branch name
            if not local.is_file():
                out.append(f"[tool.comfy] Icon points at {local.relative_to(repo)}, which is not in the repository")
    spec = comfy.get("requires-comfyui")
    if not spec:
        out.append("[tool.comfy] requires-comfyui is missing (the ComfyUI versions the pack works with)")
    else:
        try:
            SpecifierSet(str(spec))
        except InvalidSpecifier:
            out.append(f"[tool.comfy] requires-comfyui {spec!r} is not a version specifier (e.g. '>=0.3.0')")
    return out


def published_files(repo: Path = REPO) -> list[Path]:
    """Python files the Registry would publish: tracked files minus what ``.comfyignore`` leaves out."""
    tracked = subprocess.run(["git", "ls-files", "*.py"], cwd=repo, capture_output=True, text=True, check=True)
    patterns = []
    ignore = repo / ".comfyignore"
    if ignore.is_file():
        patterns = [p.strip() for p in ignore.read_text(encoding="utf-8").splitlines()
                    if p.strip() and not p.startswith("#")]

    def ignored(rel: str) -> bool:
        from fnmatch import fnmatch

        for p in patterns:
            if p.endswith("/") and (rel + "/").startswith(p):
                return True
            if fnmatch(rel, p) or fnmatch(rel.rsplit("/", 1)[-1], p):
                return True
        return False

    return [repo / rel for rel in tracked.stdout.split() if not ignored(rel)]


def code_problems(repo: Path = REPO) -> list[str]:
    files = [str(p) for p in published_files(repo)]
    run = subprocess.run([sys.executable, "-m", "ruff", "check", "--isolated", "--select", REGISTRY_RUFF_RULES,
                          "--output-format", "concise", *files], cwd=repo, capture_output=True, text=True)
    if run.returncode == 0:
        return []
    findings = [line for line in run.stdout.splitlines() if re.match(r"^\S+:\d+:\d+: ", line)]
    return [f"ruff {REGISTRY_RUFF_RULES}: {line}" for line in findings] or [f"ruff failed: {run.stderr.strip()}"]


def main() -> int:
    import tomllib

    publishing = "--publish" in sys.argv[1:]
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    problems = metadata_problems(pyproject, publishing=publishing) + code_problems()
    for p in problems:
        print(p, file=sys.stderr)
    if problems:
        return 1
    print("registry check: ok" + ("" if publishing else " (publishing also needs the addresses of "
                                                         f"{', '.join(PUBLISHER_ADDRESSES)}: --publish checks them)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
