"""The model store: atomic versions, checked weights, refusals of corrupt or half-written models,
and the bundled default model."""

import json
import shutil

import numpy as np
import pytest
import torch

from atp.errors import ModelStoreError, UnknownModelError
from atp.learn.pipeline import build_model
from atp.store import WEIGHTS, list_names, list_versions, load_model, load_version, write_model

BUNDLED = "model_store"


@pytest.fixture
def small_model(lwr4):
    return build_model(lwr4, 50, np.array([[0, -0.7, 0.2], [0.1, -0.6, 0.3]]), seed=0)


def test_write_and_load_round_trip(tmp_path, lwr4, small_model):
    v, folder = write_model(tmp_path, "m", small_model, lwr4, {"metrics": {"x": 1}})
    assert v == 1 and folder.name == "v1"
    loaded = load_model(tmp_path, "m")
    assert loaded.ident == "m/v1" and loaded.manifest["metrics"] == {"x": 1}
    for (k, a), (_, b) in zip(small_model.state_dict().items(), loaded.model.state_dict().items()):
        torch.testing.assert_close(a, b, msg=k)
    # Plain state dict: loads with weights_only=True.
    state = torch.load(folder / WEIGHTS, weights_only=True)
    assert "encoder.0.weight" in state
    v2, _ = write_model(tmp_path, "m", small_model, lwr4, {})
    assert v2 == 2 and list_versions(tmp_path, "m") == [1, 2]
    assert load_model(tmp_path, "m").version == 2
    assert load_model(tmp_path, "m", 1).version == 1


def test_crash_mid_write_leaves_nothing_a_loader_takes(tmp_path, lwr4, small_model, monkeypatch):
    def crash(*a, **k):
        raise OSError("power cut")

    monkeypatch.setattr("atp.store.os.rename", crash)
    with pytest.raises(OSError):
        write_model(tmp_path, "m", small_model, lwr4, {})
    assert list_versions(tmp_path, "m") == []
    assert list_names(tmp_path) == []
    with pytest.raises(UnknownModelError):
        load_model(tmp_path, "m")


def test_half_written_hidden_folder_is_ignored(tmp_path, lwr4, small_model):
    write_model(tmp_path, "m", small_model, lwr4, {})
    (tmp_path / "m" / ".incoming-xyz").mkdir()
    (tmp_path / "m" / ".incoming-xyz" / WEIGHTS).write_bytes(b"partial")
    assert list_versions(tmp_path, "m") == [1]


def test_tampered_weights_are_refused(tmp_path, lwr4, small_model):
    _, folder = write_model(tmp_path, "m", small_model, lwr4, {})
    data = bytearray((folder / WEIGHTS).read_bytes())
    data[-10] ^= 0xFF
    (folder / WEIGHTS).write_bytes(bytes(data))
    with pytest.raises(ModelStoreError, match="sha256"):
        load_version(folder)


def test_corrupt_and_incomplete_manifests_are_refused(tmp_path, lwr4, small_model):
    _, folder = write_model(tmp_path, "m", small_model, lwr4, {})
    good = (folder / "manifest.json").read_text()
    (folder / "manifest.json").write_text(good[: len(good) // 2])
    with pytest.raises(ModelStoreError, match="not valid JSON"):
        load_version(folder)
    doc = json.loads(good)
    del doc["normalization"]
    (folder / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(ModelStoreError, match="lacks"):
        load_version(folder)
    (folder / "manifest.json").unlink()
    with pytest.raises(ModelStoreError, match="no manifest.json"):
        load_version(folder)


def test_unknown_model_and_version(tmp_path, lwr4, small_model):
    write_model(tmp_path, "m", small_model, lwr4, {})
    with pytest.raises(UnknownModelError, match="no model 'nope'"):
        load_model(tmp_path, "nope")
    with pytest.raises(UnknownModelError, match="no version 7"):
        load_model(tmp_path, "m", 7)
    with pytest.raises(ModelStoreError, match="model name"):
        write_model(tmp_path, "../evil", small_model, lwr4, {})


def test_bundled_default_model_loads_with_its_report():
    loaded = load_model(BUNDLED, "lwr4-grasp")
    assert loaded.robot.name == "lwr4"
    m = loaded.manifest
    assert m["training"]["epochs"] == 250 and m["training"]["batch_size"] == 100
    assert m["augmentation"]["num_samples"] == 4000
    assert m["model"]["latent_continuous"] == 5 and m["model"]["latent_discrete"] == 4
    report = json.loads((loaded.path / "report.json").read_text())
    assert report["demo_codes"] == m["demo_codes"]
    assert (loaded.path / "report" / "kl.png").is_file()


def test_bundled_default_is_a_self_contained_version(tmp_path):
    """v2: its own robot copy, its home from the demonstrations and its goal region from its training
    goals; it loads and plans from a copy of its folder alone, away from the project's built-in robots."""
    from atp.constants import PAPER_GOAL_M
    from atp.learn.region import GoalRegion
    from atp.plan.planner import Planner, PlanRequest

    loaded = load_model(BUNDLED, "lwr4-grasp")
    assert loaded.version == 2
    m = loaded.manifest
    assert (loaded.path / m["robot_files"]["urdf"]).is_file()
    assert loaded.robot.urdf_path.resolve().is_relative_to(loaded.path.resolve())    # its own copy
    demos = np.load(f"{BUNDLED}/demos/paper_grasps_lwr4.npz")["positions"]
    np.testing.assert_allclose(m["home"], demos[:, 0].mean(axis=0), atol=0.02)
    region = GoalRegion.from_manifest(m)
    assert region.points_m is not None and region.contains(np.asarray(PAPER_GOAL_M))
    assert m["demo_codes"][0] == m["demo_codes"][1] != m["demo_codes"][2] == m["demo_codes"][3]
    shutil.copytree(loaded.path, tmp_path / "copy" / "lwr4-grasp" / "v2")
    alone = load_model(tmp_path / "copy", "lwr4-grasp")
    plan = Planner(alone).plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=m["demo_codes"][0])])[0]
    assert plan.goal_error_m < 1e-4


def test_the_first_format_keeps_loading():
    """v1, written before models carried their robot and goal region: it names the built-in robot and
    plans over the paper's workspace box (plus its margin), as it did."""
    from atp.constants import PAPER_GOAL_M
    from atp.learn.region import GoalRegion
    from atp.plan.planner import Planner, PlanRequest

    v1 = load_model(BUNDLED, "lwr4-grasp", 1)
    assert v1.version == 1 and "goal_region" not in v1.manifest and not (v1.path / "robot").exists()
    assert v1.robot.name == "lwr4"
    assert GoalRegion.from_manifest(v1.manifest).points_m is None
    plan = Planner(v1).plan_batch([PlanRequest(goal=PAPER_GOAL_M, c=1)])[0]
    assert plan.goal_error_m < 1e-4


def test_copied_version_is_a_new_version(tmp_path):
    shutil.copytree(f"{BUNDLED}/lwr4-grasp", tmp_path / "lwr4-grasp")
    src = tmp_path / "lwr4-grasp" / f"v{list_versions(tmp_path, 'lwr4-grasp')[-1]}"
    assert load_version(src).name == "lwr4-grasp"


def test_unreadable_weights_with_matching_sha_are_refused(tmp_path, lwr4, small_model):
    from atp.store import sha256_file

    _, folder = write_model(tmp_path, "m", small_model, lwr4, {})
    (folder / WEIGHTS).write_bytes(b"not a torch file at all")
    doc = json.loads((folder / "manifest.json").read_text())
    doc["weights"]["sha256"] = sha256_file(folder / WEIGHTS)
    (folder / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(ModelStoreError, match="weights file cannot be read"):
        load_version(folder)
