"""Reading a batch's items from a CSV: what spreadsheets write, clear errors for what they should not."""

from __future__ import annotations

import time

import pytest

from comfyui_genesistex.headless.errors import RunError
from comfyui_genesistex.headless.runs import batch


@pytest.fixture
def mesh(tmp_path):
    path = tmp_path / "cow.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    return path


def test_excel_utf8_csv_with_a_byte_order_mark(tmp_path, mesh):
    table = tmp_path / "items.csv"
    table.write_bytes("\ufeffmesh,prompt\ncow.obj,une vache tachetée\n".encode())
    (item,) = batch.batch_items(None, str(table))
    assert item.mesh == mesh.resolve() and item.prompt == "une vache tachetée"


def test_other_encodings_are_a_clear_error(tmp_path, mesh):
    table = tmp_path / "items.csv"
    table.write_bytes("mesh,prompt\ncow.obj,une vache tachetée\n".encode("latin-1"))
    with pytest.raises(RunError, match="not UTF-8 text.*CSV UTF-8"):
        batch.batch_items(None, str(table))


def test_repeated_items_are_named(tmp_path, mesh):
    table = tmp_path / "items.csv"
    table.write_text("mesh,prompt\ncow.obj,a\ncow.obj,b\ncow.obj,a\n")
    with pytest.raises(RunError, match="the same item twice") as e:
        batch.batch_items(None, str(table))
    assert str(e.value).count("cow-") == 1


def test_many_items_are_read_in_linear_time(tmp_path, mesh):
    n = 50000
    table = tmp_path / "items.csv"
    table.write_text("mesh,prompt\n" + "".join(f"cow.obj,prompt {i}\n" for i in range(n)))
    t0 = time.perf_counter()
    items = batch.batch_items(None, str(table))
    assert len(items) == n
    assert time.perf_counter() - t0 < 30  # the quadratic duplicate check alone took over a minute at this size

def test_distinct_items_get_distinct_folders(tmp_path, mesh):
    # CI once refused 50,000 distinct rows as "the same item twice": 8-hex keys collided (birthday bound)
    table = tmp_path / "items.csv"
    table.write_text("mesh,prompt\n" + "".join(f"cow.obj,prompt {i}\n" for i in range(2000)))
    items = batch.batch_items(None, str(table))
    assert len({i.key for i in items}) == 2000
    assert all(len(i.key.split("-")[-1]) == 16 for i in items)


def test_distinct_items_sharing_a_folder_name_are_refused(tmp_path, mesh, monkeypatch):
    monkeypatch.setattr(batch.BatchItem, "key", property(lambda self: "cow-0"))
    table = tmp_path / "items.csv"
    table.write_text("mesh,prompt\ncow.obj,a\ncow.obj,b\n")
    with pytest.raises(RunError, match="distinct batch items share the folder name"):
        batch.batch_items(None, str(table))
