"""``batch --server`` against a server that answers what it likes (tests/fake_comfy.py, loopback only): names
outside the output folder, answers of another shape, redirects to another origin, echoed secrets, terminal escapes,
answers too large, an item that never ends, a malformed /ws message. Every item ends done or failed, with the
reason in its error file, and nothing is written outside ``--output``."""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest
from fake_comfy import PROMPT, PROMPT_ID, fake_comfy, history

from comfyui_genesistex import cli
from comfyui_genesistex.headless import remote
from comfyui_genesistex.headless.errors import RunError
from comfyui_genesistex.headless.remote import dispatcher
from comfyui_genesistex.headless.remote import events as remote_events
from comfyui_genesistex.headless.remote import http as remote_http
from comfyui_genesistex.headless.runs import batch
from comfyui_genesistex.headless.workflows import Overrides

#: The fake server's "GLBs" are a few bytes of text: nothing here is an export to validate.
pytestmark = pytest.mark.no_gltf_validation

TOKEN = "s3cret-token-never-printed"


@pytest.fixture
def fake():
    with fake_comfy() as f:
        yield f


@pytest.fixture(autouse=True)
def tiny_prompt(monkeypatch):
    """The fake runs a two-node workflow, not a shipped one (its /object_info lists only those two nodes)."""
    monkeypatch.setattr(dispatcher, "prompt_for_specs", lambda name, specs: json.loads(json.dumps(PROMPT)))
    monkeypatch.setattr(dispatcher, "POLL_SECONDS", 0.05)


@pytest.fixture
def one_item(tmp_path, mesh_path) -> list[batch.BatchItem]:
    (tmp_path / "meshes").mkdir()
    shutil.copy(mesh_path("ico4uv.obj"), tmp_path / "meshes" / "a.obj")
    return [batch.BatchItem((tmp_path / "meshes" / "a.obj").resolve())]


def _run(fake_server, items, out_dir, headers=None, **kwargs):
    server = remote.Server(fake_server.url, headers or {}, timeout=10)
    lines: list[str] = []
    report = remote.RemoteBatch([server], "fake", items, Overrides(), out_dir, log=lines.append,
                                follow_events=kwargs.pop("follow_events", False), **kwargs).run()
    return report, lines


def _files_outside(root: Path, out_dir: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file() and out_dir not in p.parents and "meshes" not in p.parts}


def _failed_with(report, out_dir, items, text):
    assert not report.done and [k for k, _ in report.failed] == [items[0].key]
    error = (out_dir / items[0].key / batch.ERROR_FILE).read_text()
    assert text in error, error
    assert not list(out_dir.glob(f"*{batch.PARTIAL_SUFFIX}"))
    return error


class TestOutputNames:
    @pytest.mark.parametrize(("filename", "subfolder", "lands"), [
        ("../../x.glb", "", "x.glb"),
        ("..\\..\\x.glb", "", "x.glb"),
        ("/tmp/gtex_abs_test_x.glb", "", "gtex_abs_test_x.glb"),
        ("x.glb", "../..", "x.glb"),
        ("x.glb", "/etc", "x.glb"),
        ("x.glb", "genesistex_remote/../../..", "x.glb"),
        ("x.glb", "C:", "x.glb"),
        ("x.glb", "genesistex_remote", "genesistex_remote/x.glb"),
    ])
    def test_a_name_from_the_server_stays_inside_the_item_folder(self, fake, one_item, tmp_path, filename,
                                                                 subfolder, lands):
        out_dir = tmp_path / "runs" / "out"
        victim = tmp_path / "x.glb"
        victim.write_bytes(b"the user's own file")
        before = _files_outside(tmp_path, out_dir)
        fake.outputs = [{"filename": filename, "subfolder": subfolder, "type": "output"}]
        report, lines = _run(fake, one_item, out_dir)
        assert [k for k, _ in report.done] == [one_item[0].key], lines
        assert (out_dir / one_item[0].key / lands).read_bytes() == fake.output_bytes
        assert victim.read_bytes() == b"the user's own file"
        assert _files_outside(tmp_path, out_dir) == before
        assert not Path("/tmp/gtex_abs_test_x.glb").exists()

    @pytest.mark.parametrize(("filename", "why"), [
        ("x\0.glb", "control characters"),
        ("x.glb\x1b[2J", "control characters"),
        ("..", "no usable file name"),
        ("a/", "no usable file name"),
        (["x.glb"], "not text"),
        (batch.DONE_FILE, "marker file"),
    ])
    def test_a_name_that_cannot_be_a_file_fails_the_item(self, fake, one_item, tmp_path, filename, why):
        out_dir = tmp_path / "out"
        fake.outputs = [{"filename": filename, "subfolder": "", "type": "output"}]
        report, _ = _run(fake, one_item, out_dir)
        _failed_with(report, out_dir, one_item, why)

    def test_two_outputs_of_one_name_are_not_overwritten(self, fake, one_item, tmp_path):
        out_dir = tmp_path / "out"
        fake.outputs = [{"filename": "x.glb", "subfolder": "", "type": "output"},
                        {"filename": "../x.glb", "subfolder": "", "type": "output"}]
        report, _ = _run(fake, one_item, out_dir)
        _failed_with(report, out_dir, one_item, "two outputs named 'x.glb'")

    def test_a_link_in_the_work_folder_is_not_followed(self, fake, one_item, tmp_path):
        out_dir = tmp_path / "out"
        out_dir.mkdir()
        elsewhere = tmp_path / "elsewhere"
        elsewhere.mkdir()
        (elsewhere / "keep.txt").write_text("mine")
        (out_dir / f"{one_item[0].key}{batch.PARTIAL_SUFFIX}").symlink_to(elsewhere)
        report, _ = _run(fake, one_item, out_dir)
        assert len(report.done) == 1
        assert sorted(p.name for p in elsewhere.iterdir()) == ["keep.txt"]


class TestAnswersOfAnotherShape:
    @pytest.mark.parametrize(("path", "answer", "why"), [
        ("/history/prompt-1", (200, {"Content-Type": "text/html"}, b"<html>login</html>"), "not JSON"),
        ("/history/prompt-1", (200, None, [1, 2]), "JSON list, not an object"),
        ("/history/prompt-1", (200, None, {PROMPT_ID: "done"}), "str for the prompt"),
        ("/history/prompt-1", (200, None, {PROMPT_ID: {"status": {"completed": True}, "outputs": [1]}}),
         "outputs as a list"),
        ("/prompt", (200, None, {"number": 1}), "no usable prompt_id"),
        ("/prompt", (200, None, {"prompt_id": ["x"]}), "no usable prompt_id"),
        ("/prompt", (200, None, b"Internal proxy page"), "not JSON"),
        ("/upload/image", (200, None, b"ok"), "not JSON"),
    ])
    def test_every_item_ends_failed_with_its_reason_and_the_exit_code_says_so(self, fake, one_item, tmp_path,
                                                                              path, answer, why, capsys):
        fake.answers[path] = answer
        out_dir = tmp_path / "out"
        csv = tmp_path / "items.csv"
        csv.write_text("mesh,prompt\nmeshes/a.obj,\n")
        code = cli.main(["batch", "fake", "--server", fake.url, "--csv", str(csv), "--output", str(out_dir),
                         "--quiet"])
        cap = capsys.readouterr()
        assert code == 1, cap.out + cap.err
        assert "0 done, 0 skipped, 1 failed" in cap.out
        error = (out_dir / one_item[0].key / batch.ERROR_FILE).read_text()
        assert why in error, error
        assert not list(out_dir.glob(f"*{batch.PARTIAL_SUFFIX}"))
        assert "Traceback" not in cap.err

    @pytest.mark.parametrize("answer", [
        (200, None, [1, 2, 3]),
        (200, {"Content-Type": "text/html"}, b"<html>hello</html>"),
        (200, None, {"GTexLoadMesh": 5}),
        (200, None, {"GTexLoadMesh": {"input": {"required": {"mesh_file": 3}}}}),
        (404, None, b"{}"),
    ])
    def test_an_object_info_of_another_shape_is_one_line(self, fake, tmp_path, answer, capsys, one_item):
        fake.answers["/object_info"] = answer
        code = cli.main(["batch", "fake", "--server", fake.url, "--meshes", str(tmp_path / "meshes"), "--output",
                         str(tmp_path / "out"), "--quiet"])
        err = capsys.readouterr().err
        assert code == 2 and "not a ComfyUI server we can use" in err and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1
        assert fake.paths("POST") == []  # nothing uploaded or queued

    def test_a_huge_object_info_is_refused_before_it_is_read(self, fake, tmp_path, monkeypatch):
        monkeypatch.setattr(remote_http, "MAX_JSON_BYTES", 1000)
        fake.answers["/object_info"] = (200, None, {"GTexLoadMesh": {"x": "y" * 5000}})
        with pytest.raises(RunError, match=r"not a ComfyUI server we can use .*more than this client takes"):
            remote.RemoteBatch([remote.Server(fake.url)], "fake", [], Overrides(), tmp_path / "out").run()

    def test_a_huge_history_fails_the_item(self, fake, one_item, tmp_path, monkeypatch):
        fake.answers["/history/prompt-1"] = (200, None, history([{"filename": "x" * 3000 + ".glb"}]))
        monkeypatch.setattr(remote_http, "MAX_JSON_BYTES", 2000)
        report, _ = _run(fake, one_item, tmp_path / "out")
        _failed_with(report, tmp_path / "out", one_item, "more than this client takes (2000 bytes)")

    @pytest.mark.parametrize("with_length", [True, False])
    def test_a_download_over_the_limit_fails_and_leaves_nothing(self, fake, one_item, tmp_path, monkeypatch,
                                                                 with_length):
        monkeypatch.setattr(remote_http, "MAX_DOWNLOAD_BYTES", 4096)
        big = b"glTF" + b"\0" * 20000

        def view(h):
            if "type=input" in h.path:
                return h.send(404, b"{}")
            h.send_response(200)
            if with_length:
                h.send_header("Content-Length", str(len(big)))
            else:
                h.send_header("Connection", "close")
            h.end_headers()
            h.wfile.write(big)
            h.close_connection = True

        fake.answers["/view"] = view
        report, _ = _run(fake, one_item, tmp_path / "out")
        _failed_with(report, tmp_path / "out", one_item, "more than this client takes")


class TestCredentials:
    def test_a_redirect_to_another_origin_gets_no_credentials(self, tmp_path, one_item):
        with fake_comfy() as server, fake_comfy() as other:
            server.answers["/object_info"] = (302, {"Location": f"{other.url}/object_info"}, b"")
            with pytest.raises(RunError) as e:
                remote.RemoteBatch([remote.Server(server.url, {"Authorization": f"Bearer {TOKEN}"})], "fake",
                                   one_item, Overrides(), tmp_path / "out").run()
            assert other.requests == []
            assert "redirected /object_info to another address" in str(e.value) and TOKEN not in str(e.value)

    def test_a_redirect_within_the_origin_is_followed(self, fake, one_item, tmp_path):
        fake.answers["/history/prompt-1"] = (302, {"Location": "/history/prompt-1/again"}, b"")
        fake.answers["/history/prompt-1/again"] = (200, None, history(fake.outputs))
        report, lines = _run(fake, one_item, tmp_path / "out", headers={"Authorization": f"Bearer {TOKEN}"})
        assert len(report.done) == 1, lines
        again = [h for _, p, h, _ in fake.requests if p == "/history/prompt-1/again"]
        assert again and again[0]["Authorization"] == f"Bearer {TOKEN}"

    def test_header_values_with_line_breaks_are_refused_by_name(self):
        for bad in (f"Authorization: Bearer {TOKEN}\r\nX-Evil: 1", f"X-Token: {TOKEN}\n", f"X-Token: {TOKEN}\0"):
            with pytest.raises(RunError, match="--server-header X-Token|--server-header Authorization") as e:
                remote.parse_servers(["http://127.0.0.1:1"], None, [bad])
            assert TOKEN not in str(e.value) and "line break" in str(e.value)
        with pytest.raises(RunError, match="not a valid header name"):
            remote.parse_servers(["http://127.0.0.1:1"], None, ["Bad Name: x"])
        with pytest.raises(RunError, match="http:// or https://") as e:
            remote.parse_servers([f"ftp://alice:{TOKEN}@gpu1:21"], None, [])
        assert TOKEN not in str(e.value)

    def test_user_and_password_in_the_url_are_sent_and_never_shown(self, fake, one_item, tmp_path, capsys):
        echo = f"bad prompt from {TOKEN} (Authorization: %s)"

        def refuse(h):
            h.send(400, (echo % h.headers.get("Authorization")).encode())

        fake.answers["/prompt"] = refuse
        host = fake.url.split("//")[1]
        out_dir = tmp_path / "out"
        code = cli.main(["batch", "fake", "--server", f"http://alice:{TOKEN}@{host}", "--server-header",
                         f"X-Api-Key: {TOKEN}-2", "--meshes", str(tmp_path / "meshes"), "--output", str(out_dir)])
        cap = capsys.readouterr()
        assert code == 1
        auth = [h.get("Authorization", "") for _, p, h, _ in fake.requests if p == "/object_info"]
        assert auth and auth[0].startswith("Basic ")  # the URL's user:password went as Basic auth
        error = (out_dir / one_item[0].key / batch.ERROR_FILE).read_text()
        basic = auth[0].split()[1]
        for text in (cap.out, cap.err, error):
            assert TOKEN not in text and basic not in text
        assert "refused the prompt (400): bad prompt from *** (Authorization: Basic ***)" in error


def test_terminal_escapes_from_the_server_are_not_printed(fake, one_item, tmp_path, capsys):
    status = {"status_str": "error", "completed": False, "messages": [
        ["execution_error", {"node_type": "GTexExportGLB\x1b]0;pwned\x07", "node_id": "2",
                             "exception_type": "ValueError", "exception_message": "\x1b[31mboom\x1b[0m\x1b[2J"}]]}
    fake.answers["/history/prompt-1"] = (200, None, history([], status))
    out_dir = tmp_path / "out"
    code = cli.main(["batch", "fake", "--server", fake.url, "--meshes", str(tmp_path / "meshes"), "--output",
                     str(out_dir)])
    cap = capsys.readouterr()
    assert code == 1
    error = (out_dir / one_item[0].key / batch.ERROR_FILE).read_text()
    assert "GTexExportGLB (node 2): ValueError: boom" in error
    for text in (cap.out, cap.err, error):
        assert "\x1b" not in text and "\x07" not in text


def test_a_timed_out_item_is_taken_off_its_server(fake, one_item, tmp_path):
    fake.answers["/history/prompt-1"] = (200, None, {})  # never ends
    fake.running = [[1, PROMPT_ID, {}, {}, []]]
    t0 = time.monotonic()
    report, lines = _run(fake, one_item, tmp_path / "out", item_timeout=1.0)
    assert time.monotonic() - t0 < 30
    _failed_with(report, tmp_path / "out", one_item, "did not finish in 1 s (--item-timeout)")
    deletes = [json.loads(b) for m, p, _, b in fake.requests if (m, p) == ("POST", "/queue")]
    assert deletes == [{"delete": [PROMPT_ID]}]
    assert ("POST", "/interrupt") in [(m, p) for m, p, _, _ in fake.requests]
    assert not any("stopped answering" in line for line in lines)  # the server is not dropped for a slow item


class TestWebsocket:
    @pytest.mark.parametrize("message", [
        {"type": "progress", "data": {"prompt_id": PROMPT_ID, "value": "abc", "max": 4}},
        {"type": "progress", "data": {"prompt_id": PROMPT_ID, "value": 1e400, "max": 4}},
        {"type": "progress", "data": {"prompt_id": PROMPT_ID, "value": [1], "max": {}}},
        {"type": "executing", "data": {"prompt_id": ["x"], "node": "3"}},
        ["not", "an", "object"],
    ])
    def test_a_malformed_message_is_dropped(self, message):
        events = remote_events.ServerEvents("http://127.0.0.1:1", {}, "c")
        events.watch(PROMPT_ID)
        events._message(json.dumps(message).replace("1e400", "1e999").encode())
        assert events.prompts[PROMPT_ID].value == 0

    def test_a_listener_that_dies_falls_back_to_polling(self, fake, one_item, tmp_path, monkeypatch):
        fake.ws_messages = [json.dumps({"type": "status", "data": {}}).encode()] * 3

        def broken(self, data):
            raise RuntimeError("a bug in the listener")

        monkeypatch.setattr(remote_events.ServerEvents, "_message", broken)
        monkeypatch.setattr(dispatcher, "WS_CHECK_SECONDS", 30.0)
        done = threading.Event()
        result = {}

        def go():
            result["report"], result["lines"] = _run(fake, one_item, tmp_path / "out", follow_events=True)
            done.set()

        threading.Thread(target=go, daemon=True).start()
        assert done.wait(20), "the batch kept waiting on a dead listener"
        assert len(result["report"].done) == 1, result["lines"]
