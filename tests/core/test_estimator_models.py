"""The CLI's check of the Marigold folders a workflow's estimate nodes name (missing ones named with where they go
and where to get them, before any work), and ``--tiny-models``' stand-ins written into the run's own folder."""

from __future__ import annotations

import json
import types

from comfyui_genesistex.headless.runs import estimators


def _prompt(material="marigold-iid-appearance-v1-1", normals="marigold-normals-v1-1") -> dict:
    return {"5": {"class_type": "GTexMaterialEstimate", "inputs": {"model": material, "images": ["4", 3]}},
            "6": {"class_type": "GTexNormalEstimate", "inputs": {"model": normals, "images": ["4", 3]}},
            "7": {"class_type": "GTexBakeViews", "inputs": {"images": ["5", 0]}}}


def _folder_paths(tmp_path, extra=None):
    paths = {"marigold": ([str(extra)], set())} if extra else {}
    return types.SimpleNamespace(models_dir=str(tmp_path / "models"), folder_names_and_paths=paths)


class TestMissingEstimatorModels:
    def test_each_missing_folder_is_named_with_where_it_goes(self, tmp_path):
        problems = estimators.missing_estimator_models(_folder_paths(tmp_path), _prompt())
        assert len(problems) == 2
        assert problems[0].startswith("node 5 (GTexMaterialEstimate): Marigold model folder "
                                      "'marigold-iid-appearance-v1-1' not found")
        assert "prs-eth/marigold-normals-v1-1" in problems[1] and "--tiny-models" in problems[1]
        assert str(tmp_path / "models" / "marigold" / "marigold-normals-v1-1") in problems[1]

    def test_a_folder_in_any_marigold_path_counts(self, tmp_path):
        extra = tmp_path / "elsewhere"
        (extra / "marigold-normals-v1-1").mkdir(parents=True)
        (extra / "marigold-normals-v1-1" / "model_index.json").write_text("{}")
        (tmp_path / "models" / "marigold" / "marigold-iid-appearance-v1-1").mkdir(parents=True)  # no index: no model
        problems = estimators.missing_estimator_models(_folder_paths(tmp_path, extra), _prompt())
        assert [p.split(":")[0] for p in problems] == ["node 5 (GTexMaterialEstimate)"]

    def test_a_name_is_never_a_path_outside(self, tmp_path):
        (tmp_path / "outside").mkdir()
        (tmp_path / "outside" / "model_index.json").write_text("{}")
        problems = estimators.missing_estimator_models(_folder_paths(tmp_path), _prompt("../../outside", "x"))
        assert len(problems) == 2  # "../../outside" is looked up as models/marigold/outside only


def test_tiny_stand_ins_go_into_the_run_folder_first(tmp_path):
    extra = tmp_path / "user_models"
    extra.mkdir()
    fp = _folder_paths(tmp_path, extra)
    written = estimators.provide_tiny_estimators(fp, _prompt(), tmp_path / "run")
    assert [p.name for p in written] == ["marigold-iid-appearance-v1-1", "marigold-normals-v1-1"]
    kinds = [json.loads((p / "model_index.json").read_text())["_class_name"] for p in written]
    assert kinds == ["MarigoldIntrinsicsPipeline", "MarigoldNormalsPipeline"]
    assert fp.folder_names_and_paths["marigold"][0][0] == str(tmp_path / "run" / "marigold")
    assert str(extra) in fp.folder_names_and_paths["marigold"][0] and not list(extra.iterdir())  # theirs untouched
    assert estimators.missing_estimator_models(fp, _prompt()) == []
    assert estimators.provide_tiny_estimators(fp, _prompt(), tmp_path / "run") == []  # written once
