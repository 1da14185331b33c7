"""Real ComfyUI servers on loopback: the installation's own main.py (--cpu, a free loopback port) with GenesisTex and
the tiny-model nodes installed in a work folder of its own. Used by tests/browser, tests/remote and
benchmarks/bench_remote.py."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from ..engine import locate


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, url: str, proc: subprocess.Popen, workdir: Path, log: Path, comfy: Path):
        self.url, self.proc, self.workdir, self.log, self.comfy = url, proc, workdir, log, comfy

    def get(self, path: str, timeout: float = 10):
        with urllib.request.urlopen(self.url + path, timeout=timeout) as r:
            return json.loads(r.read().decode())

    def log_tail(self, n: int = 60) -> str:
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()


class ServerStartError(RuntimeError):
    pass


def _start(work: Path, comfy: Path, plugin: bool) -> Server:
    """Start a server process on ``comfy`` with its folders under ``work``; it is not answering yet."""
    for d in ("input/3d", "output", "temp", "custom_nodes", "user"):
        (work / d).mkdir(parents=True, exist_ok=True)
    if plugin:
        (work / "custom_nodes" / locate.PLUGIN_DIR_NAME).symlink_to(locate.REPO_ROOT, target_is_directory=True)
    (work / "custom_nodes" / locate.TINY_MODELS_DIR_NAME).symlink_to(locate.TINY_MODELS_DIR, target_is_directory=True)
    # extra_model_paths.yaml's custom_nodes entry adds our folder to the host's custom node search path
    (work / "extra_paths.yaml").write_text(f"gtex:\n  base_path: {work}\n  custom_nodes: custom_nodes\n")
    port = free_port()
    cmd = [sys.executable, "main.py", "--cpu", "--listen", "127.0.0.1", "--port", str(port), "--disable-auto-launch",
           "--input-directory", str(work / "input"), "--output-directory", str(work / "output"),
           "--temp-directory", str(work / "temp"), "--extra-model-paths-config", str(work / "extra_paths.yaml")]
    if "--user-directory" in (comfy / "comfy" / "cli_args.py").read_text():
        cmd += ["--user-directory", str(work / "user")]
    log = work / "server.log"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, cwd=comfy, stdout=fh, stderr=subprocess.STDOUT, env=env)
    return Server(f"http://127.0.0.1:{port}", proc, work, log, comfy)


def _wait_ready(server: Server, deadline: float, startup_s: float) -> None:
    while True:
        if server.proc.poll() is not None:
            raise ServerStartError(f"ComfyUI server exited with {server.proc.returncode}:\n{server.log_tail()}")
        try:
            if server.get("/object_info/CheckpointLoaderSimple", timeout=5):
                return
        except OSError:
            pass
        if time.time() > deadline:
            raise ServerStartError(f"ComfyUI server did not come up in {startup_s:.0f} s:\n{server.log_tail()}")
        time.sleep(1)


@contextlib.contextmanager
def comfy_servers(works: list[Path], comfy: Path, plugin: bool = True, startup_s: float = 240):
    """One server per folder of ``works`` (see :func:`comfy_server`), started together (their start-up is mostly
    imports and disk); all answer when this yields them. Stopped on exit."""
    started: list[Server] = []
    try:
        for work in works:
            started.append(_start(work, comfy, plugin))
        deadline = time.time() + startup_s
        for server in started:
            _wait_ready(server, deadline, startup_s)
        yield started
    finally:
        for server in started:
            server.stop()


@contextlib.contextmanager
def comfy_server(work: Path, comfy: Path, plugin: bool = True, startup_s: float = 240):
    """A server on ``comfy`` (a ComfyUI folder) with its input/output/temp/user folders under ``work``; ``plugin``
    False starts it without GenesisTex (the tiny-model nodes only). Stopped on exit."""
    with comfy_servers([work], comfy, plugin, startup_s) as (server,):
        yield server
