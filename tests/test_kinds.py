"""--motion-types auto: the kinds of motion found from the demonstrations alone (atp/learn/kinds.py), and the
kind term that lines the discrete codes up with them (atp/learn/training.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from atp.errors import InvalidArgumentError
from atp.learn.augmentation import AugmentationConfig
from atp.learn.demos import load_demonstrations
from atp.learn.kinds import demo_distances, find_kinds
from atp.learn.pipeline import evaluate, fit
from atp.learn.training import KIND_WEIGHT, KINDS_CAPACITY_CONTINUOUS_NATS, TrainConfig, motion_types_overrides
from atp.plan.planner import Planner
from atp.store import load_model

from conftest import PAPER_DEMOS

def test_the_papers_demonstrations_are_two_kinds(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    kinds = find_kinds(lwr4, demos)
    assert kinds.count == 2 and kinds.kind == (0, 0, 1, 1)
    doc = kinds.to_dict()
    assert doc["silhouette_by_count"]["2"] > doc["silhouette_by_count"]["3"]      # the evidence that chose 2
    assert doc["approach_axis"] == [0.0, 0.0, 1.0]
    d = kinds.distances
    assert np.allclose(d, d.T) and np.all(np.diag(d) == 0)
    assert max(d[0, 1], d[2, 3]) < min(d[0, 2], d[0, 3], d[1, 2], d[1, 3])


def test_the_distance_ignores_where_the_goal_is(lwr4):
    """A demonstration and its copy projected 10 cm away are one kind (the distance is taken after moving
    one onto the other's goal); a demonstration of another kind is far."""
    from atp.plan.projection import project

    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions
    goal = lwr4.fk(demos[0, -1]) + np.array([0.1, 0.0, 0.0])
    moved = project(lwr4, demos[:1], goal[None])[0].positions
    d = demo_distances(lwr4, np.stack([demos[0], moved, demos[2]]))
    assert d[0, 1] < 0.1 * d[0, 2]


def test_kinds_taught_at_several_goals(lwr4):
    """Two of the paper's demonstrations (a bottle grasp, a bag grasp), each copied onto two more goals: two
    kinds, the copies with their demonstration. (Copies of both bottle grasps would be two tight groups
    0.2 m apart, which the silhouette splits: docs/decisions.md.)"""
    from atp.plan.projection import project

    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions[[0, 2]]
    out, kind_of = [], []
    for k, demo in enumerate(demos):
        for shift in ([0, 0, 0], [0.06, 0, 0], [-0.05, 0.03, 0]):
            goal = lwr4.fk(demo[-1]) + np.asarray(shift)
            out.append(project(lwr4, demo[None], goal[None])[0].positions)
            kind_of.append(k)
    found = find_kinds(lwr4, np.stack(out))
    assert found.count == 2 and found.kind == (0, 0, 0, 1, 1, 1)


def test_a_hand_that_comes_tilted_another_way_is_another_kind(lwr4):
    """The benchmark family (bench/family.py): three kinds each taught at six goals, two of them (top, sweep)
    with hand paths as close as two goals of one kind but approach axes 45 degrees apart: three kinds,
    each demonstration in its own; with every third demonstration only (two goals a kind), the same."""
    from bench import family

    demos = family.demonstrations(lwr4)
    truth = tuple(family.kinds().index(label.rsplit("_", 1)[0]) for label in demos.labels)
    found = find_kinds(lwr4, demos.positions)
    assert found.count == 3 and found.kind == truth
    assert max(found.silhouette_by_count, key=found.silhouette_by_count.get) == 3
    few = find_kinds(lwr4, demos.positions[::3])
    assert few.count == 3 and few.kind == truth[::3]


def test_the_silhouette_of_a_clean_split_is_high_and_of_a_wrong_one_low():
    from atp.learn.kinds import mean_silhouette

    d = np.array([[0, 1, 9, 9], [1, 0, 9, 9], [9, 9, 0, 1], [9, 9, 1, 0]], dtype=float)
    assert mean_silhouette(d, np.array([0, 0, 1, 1])) == pytest.approx(8 / 9)
    assert mean_silhouette(d, np.array([0, 1, 0, 1])) < 0
    assert mean_silhouette(d, np.array([0, 1, 2, 2])) == pytest.approx(0.5 * 8 / 9)   # two alone: 0 each


def test_auto_needs_three_demonstrations(lwr4):
    demos = load_demonstrations(PAPER_DEMOS, lwr4).positions[:2]
    with pytest.raises(InvalidArgumentError, match="at least 3 demonstrations") as e:
        find_kinds(lwr4, demos)
    assert e.value.field == "motion_types"


def test_the_kind_term_lines_the_codes_up_with_the_kinds(lwr4):
    """A short training with the kind term: every demonstration encodes to its kind's code; without the
    kinds the term is refused."""
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    kinds = find_kinds(lwr4, demos.positions)
    cfg = TrainConfig(seed=3, epochs=12, **motion_types_overrides(kinds.count, kinds_found=True))
    assert cfg.kind_weight == KIND_WEIGHT and cfg.capacity_continuous_max_nats == KINDS_CAPACITY_CONTINUOUS_NATS
    result = fit(lwr4, demos, AugmentationConfig(num_samples=1000, seed=3), cfg, kinds=kinds)
    report = evaluate(result, lwr4, demos)
    codes = report["demo_codes"]
    assert codes[0] == codes[1] != codes[2] == codes[3]
    assert report["kinds_found"]["count"] == 2
    with pytest.raises(InvalidArgumentError, match="kind term"):
        fit(lwr4, demos, AugmentationConfig(num_samples=200, seed=3), cfg)


def test_atp_train_motion_types_auto(tmp_path):
    store = tmp_path / "store"
    cmd = [sys.executable, "-m", "atp.cli.train", PAPER_DEMOS, "--store", str(store), "--name", "auto",
           "--epochs", "8", "--samples", "600", "--motion-types", "auto", "--no-pictures", "--quiet"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["kinds_found"] == {"count": 2, "kind_of_demo": [0, 0, 1, 1]}
    report = json.loads((store / "auto" / "v1" / "report.json").read_text())
    assert report["kinds_found"]["rule"].startswith("single linkage")
    manifest = json.loads((store / "auto" / "v1" / "manifest.json").read_text())
    assert manifest["training"]["capacity_continuous_max_nats"] == KINDS_CAPACITY_CONTINUOUS_NATS
    Planner(load_model(store, "auto"))                              # the stored model loads and plans
    bad = subprocess.run([*cmd[:-4], "--motion-types", "some"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "neither auto nor a number" in bad.stderr


def test_atp_train_auto_augments_a_kind_between_its_goals(tmp_path):
    """`atp-train --motion-types auto` on a kind shown at several goals (a bottle grasp copied onto two more
    goals, and a bag grasp): the manifest records the kinds' augmentation (atp.learn.augmentation's
    kinds_augmentation) and z's capacity, and `--set
    augmentation.kind_blend=null` turns the blend off."""
    import json
    import subprocess
    import sys

    from atp.learn.augmentation import kinds_augmentation
    from atp.learn.demos import Demonstrations, save_demonstrations
    from atp.plan.projection import project
    from atp.robot.kinematics import get_robot

    lwr4 = get_robot("lwr4")
    demos = load_demonstrations(PAPER_DEMOS, lwr4)
    pos = demos.positions
    copies = [project(lwr4, pos[:1], (lwr4.fk(pos[0, -1]) + np.array(s))[None])[0].positions
              for s in ([0.05, 0, 0], [-0.04, 0.03, 0])]
    path = tmp_path / "several.npz"
    save_demonstrations(path, Demonstrations(robot="lwr4", joint_names=demos.joint_names,
                                             positions=np.stack([pos[0], *copies, pos[2]]),
                                             labels=("a", "a2", "a3", "c")))
    for extra, expected in (([], kinds_augmentation()), (["--set", "augmentation.kind_blend=null"],
                                                         {**kinds_augmentation(), "kind_blend": None})):
        store = tmp_path / f"store{len(extra)}"
        out = subprocess.run([sys.executable, "-m", "atp.cli.train", str(path), "--store", str(store), "--name", "k",
                              "--motion-types", "auto", "--epochs", "2", "--samples", "300", "--quiet",
                              "--no-pictures", *extra], capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        manifest = json.loads((store / "k" / "v1" / "manifest.json").read_text())
        assert {k: manifest["augmentation"][k] for k in expected} == expected
        assert manifest["training"]["capacity_continuous_max_nats"] == KINDS_CAPACITY_CONTINUOUS_NATS
