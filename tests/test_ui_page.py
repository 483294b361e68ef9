"""The page object in this process against a real service (no browser): a burst of slider changes ends on
the last one (latest wins), the goal handle and the number fields follow each other, and a robot with
meshes is fetched from the service and drawn."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from atp.learn.pipeline import build_model
from atp.store import write_model
from atp_client.zconfig import free_loopback_port
from test_service_support import copy_model_version, running_service
from ui_support import running_page, wait

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def store(tmp_path_factory, iiwa):
    root = tmp_path_factory.mktemp("store")
    shutil.copytree(ROOT / "model_store" / "lwr4-grasp", root / "lwr4-grasp")
    shutil.copytree(ROOT / "model_store" / "demos", root / "demos")
    write_model(root, "iiwa-untrained", build_model(iiwa, 50, np.array([[0, -0.7, 0.2], [0.1, -0.6, 0.3]]), seed=0),
                iiwa, {})
    return root


@pytest.fixture(scope="module")
def page(tmp_path_factory, store):
    with running_service(tmp_path_factory.mktemp("svc"), store=store, instance_id="page") as svc:
        with running_page(svc.endpoint) as p:
            yield p


def test_models_and_versions_are_offered(page):
    assert set(page.model_dd.options) == {"lwr4-grasp/v1", "lwr4-grasp/v2", "iiwa-untrained/v1"}
    assert page.model_dd.value == "lwr4-grasp/v2"                   # the newest version of the default model


def test_a_burst_of_changes_ends_on_the_last_and_never_goes_back(page):
    seen = []
    orig = page.status.content

    values = [round(0.1 * i, 2) for i in range(1, 21)]
    for v in values:                               # as fast as a drag can go: each assignment plans
        page._z_sliders[1].value = v
        seen.append(page.plan_seq)
    last = page._plans.last_submitted
    # the status is written last, after the plan is drawn: wait for it (page.plan is set before)
    wait(lambda: f'data-seq="{last}"' in page.status.content, 20.0)
    assert page.plan.z[1] == pytest.approx(values[-1])
    assert page.plan_seq == last                            # the last request is the one shown
    assert seen == sorted(seen)                             # what was shown only ever moved forward
    assert page._plans.dropped > 0                          # some were overtaken before they ran
    assert page.status.content != orig


def _drawn_link_poses(arm) -> dict[str, np.ndarray]:
    """Every link's base-frame pose as composed from the arm frames' poses the server sent."""
    import viser.transforms as vtf

    local = {}
    for m, f in zip(arm.motions, arm.frames):
        t = np.eye(4)
        t[:3, :3] = vtf.SO3(np.asarray(f.wxyz)).as_matrix()
        t[:3, 3] = f.position
        local[m.child] = (m.parent, t)
    out: dict[str, np.ndarray] = {}

    def world(link):
        if link not in out:
            out[link] = world(local[link][0]) @ local[link][1] if link in local else np.eye(4)
        return out[link]

    return {link: world(link) for link in local}


def test_a_plan_is_drawn_where_its_kinematics_put_it_and_sends_only_poses(page, lwr4):
    """The hand path's bones are the plan's hand path, the arm's flange frame at the shown phase is the
    FK of that waypoint; and a new plan sends node and bone poses and the status only (what viser's client
    draws in the frame that applies them: bench/bench_ui.py relies on it)."""
    shown = page._plans.last_submitted                 # the page's first plan drawn (it builds the band)
    wait(lambda: f'data-seq="{shown}"' in page.status.content, 20.0)
    sent = []
    ws = page.server._websock_server            # viser's message queue (private: the property under test)
    orig = ws.queue_message
    ws.queue_message = lambda m: (sent.append(type(m).__name__), orig(m))[1]
    try:
        page.phase.value = 1.0
        page._z_sliders[1].value = 0.35
        last = page._plans.last_submitted
        wait(lambda: f'data-seq="{last}"' in page.status.content, 20.0)
    finally:
        ws.queue_message = orig
    plan = page.plan
    np.testing.assert_allclose(page._path.positions(), lwr4.fk(plan.positions), atol=1e-6)
    flange = _drawn_link_poses(page._arm)[lwr4.ee_link]
    np.testing.assert_allclose(flange[:3, 3], lwr4.fk(plan.positions[-1:])[0], atol=1e-6)
    assert set(sent) <= {"SetPositionMessage", "SetOrientationMessage", "SetBonePositionMessage",
                         "SetBoneOrientationMessage", "GuiUpdateMessage"}, sent
    assert "SetBonePositionMessage" in sent and "SetOrientationMessage" in sent


def test_goal_handle_and_fields_follow_each_other(page):
    page.goal_handle.position = (0.05, -0.65, 0.25)
    page._on_goal_drag()                                    # what a drag in the browser calls
    assert [f.value for f in page.goal_fields] == pytest.approx([0.05, -0.65, 0.25])
    wait(lambda: np.allclose(page.plan.goal, [0.05, -0.65, 0.25]), 20.0)
    page.goal_fields[2].value = 0.3                         # a typed number moves the handle
    assert np.allclose(page.goal_handle.position, (0.05, -0.65, 0.3))
    wait(lambda: np.allclose(page.plan.goal, [0.05, -0.65, 0.3]), 20.0)


def test_the_goal_handles_orientation_and_free_yaw(page, lwr4):
    """Orientation on: the handle takes the shown plan's final hand orientation and the plan keeps it;
    turned by its rings, the plan follows; free yaw: only the hand's z axis along the handle's."""
    from atp.robot.orientation import rotation_angle
    from atp_ui.kinematics import wxyz_matrix

    page.model_dd.value = "lwr4-grasp/v2"
    wait(lambda: page.view.name == "lwr4-grasp" and page.plan is not None, 30.0)
    page.orient_cb.value = True
    wait(lambda: page.plan.goal_orientation_error_rad is not None, 20.0)
    assert page.plan.goal_orientation_error_rad < 1e-3 and page.plan.raw_goal_orientation_error_rad < 0.05
    turned = wxyz_matrix(page.goal_handle.wxyz) @ wxyz_matrix((np.cos(0.15), np.sin(0.15), 0.0, 0.0))
    from atp_ui.kinematics import matrix_wxyz
    page.goal_handle.wxyz = tuple(matrix_wxyz(turned))                  # as a drag of its x ring does
    page._on_goal_drag()
    wait(lambda: page.plan.raw_goal_orientation_error_rad > 0.2, 20.0)
    hand = lwr4.fk_pose(np.asarray(page.plan.positions)[-1])[:3, :3]
    assert rotation_angle(hand, turned) < 1e-3 and "hand orientation" in page.status.content
    page.free_yaw_cb.value = True
    wait(lambda: page.plan.goal_orientation is not None and "axis" in page.plan.goal_orientation, 20.0)
    hand = lwr4.fk_pose(np.asarray(page.plan.positions)[-1])[:3, :3]
    assert np.arccos(np.clip(hand[:, 2] @ turned[:, 2], -1, 1)) < 0.01 and "free yaw" in page.status.content
    page.free_yaw_cb.value = False
    page.orient_cb.value = False
    wait(lambda: page.plan.goal_orientation_error_rad is None, 20.0)


def test_from_demo_sets_its_code_and_plans_it(page):
    page.demo_dd.value = page.demo_dd.options[2]              # "1: bottle_down_30deg"
    demo = page.view.demos[1]
    wait(lambda: page.plan is not None and page.plan.c == demo["c"]
         and np.allclose(page.plan.z, demo["z"], atol=0.03), 20.0)   # z on the sliders' 0.05 grid
    assert page.c_dd.value.startswith(f"{demo['c']}: ")


def test_play_moves_the_arm_through_the_plan(page):
    page.phase.value = 0.0
    page.play.value = True
    try:
        wait(lambda: 0.2 < page.phase.value < 1.0, 10.0)
    finally:
        page.play.value = False
    seen = page.phase.value
    time.sleep(0.3)
    assert page.phase.value == seen                           # stopped
    page.phase.value = 1.0


def test_a_robot_with_meshes_comes_from_the_service(page, iiwa):
    page.model_dd.value = "iiwa-untrained/v1"
    wait(lambda: page.view.name == "iiwa-untrained", 30.0)
    robot = page.view.robot
    assert robot.name == "iiwa" and len(robot.urdf.scene.geometry) >= 7     # link meshes loaded
    assert any(Path(robot.folder.name, "robot", "meshes").rglob("*.obj"))     # fetched from the service
    q = np.asarray(page.view.detail["manifest"]["home"])
    np.testing.assert_allclose(robot.hand_path(q[None]), iiwa.fk(q[None]), atol=1e-6)
    assert "demonstrations not drawn" in page.model_info.content
    page.model_dd.value = "lwr4-grasp/v2"
    wait(lambda: page.view.name == "lwr4-grasp" and page.plan is not None, 30.0)


def test_a_version_the_service_loads_later_appears_in_the_selector(page, store):
    shown = page.model_dd.value
    copy_model_version(store, 3)                     # the service rescans its store every second
    wait(lambda: "lwr4-grasp/v3" in page.model_dd.options, 20.0)
    assert page.model_dd.value == shown              # what the user looks at stays


def test_a_named_scene_is_planned_around_and_its_obstacles_drawn(page, lwr4):
    """The `scene` field: plans go around the obstacles put on atp/scene/<name>, the page draws them (from
    the service's atp/scenes), redraws when a newer version is put, clears them with the field, and shows
    an unknown scene as the service's error."""
    import json

    from atp.robot.spheres import arm_spheres

    page.model_dd.value = "lwr4-grasp/v2"
    wait(lambda: page.view.name == "lwr4-grasp" and page.plan is not None, 30.0)
    free = page.plan
    q = np.asarray(free.positions)[30]
    centre = arm_spheres(lwr4).world_centers(lwr4.chain.joint_transforms(q[None]))[0, 20]
    ball = {"shape": "sphere", "center": (centre + [0.02, -0.01, 0.015]).tolist(), "radius": 0.05, "name": "ball"}
    session = page.client.session                    # the page's own zenoh session stands in for a perception node
    session.put("atp/scene/ui_shelf", json.dumps({"obstacles": [ball]}))
    wait(lambda: page.client.scenes("ui_shelf", timeout_s=5.0), 10.0)
    page.scene_field.value = "ui_shelf"
    wait(lambda: "ui_shelf v1" in page.status.content, 30.0)       # the status is the last thing shown
    assert any(s["name"] == "ui_shelf" for s in page.plan.scenes) and "clearance" in page.status.content
    assert page.obstacles == [ball] and len(page._obstacle_nodes) == 1
    assert page.plan.min_clearance_m >= 0.01 and not np.allclose(page.plan.positions, free.positions)
    far = [{"shape": "sphere", "center": [2.0, 2.0, 2.0], "radius": 0.1},
           {"shape": "box", "center": [-2.0, 2.0, 0.0], "half_extents": [0.1, 0.1, 0.1]}]
    session.put("atp/scene/ui_shelf", json.dumps(far))
    wait(lambda: page.client.scenes("ui_shelf", timeout_s=5.0)[0]["version"] == 2, 10.0)
    page._z_sliders[1].value = 0.25                  # the next plan sees version 2
    wait(lambda: "ui_shelf v2" in page.status.content, 30.0)
    assert page.obstacles == far and len(page._obstacle_nodes) == 2
    page.scene_field.value = ""
    wait(lambda: 'data-scenes=""' in page.status.content, 30.0)
    assert page.obstacles == [] and page._obstacle_nodes == [] and "clearance" not in page.status.content
    page.scene_field.value = "never_put"
    wait(lambda: 'data-state="error"' in page.status.content, 30.0)
    assert "never_put" in page.status.content and "invalid_argument" in page.status.content
    page.scene_field.value = ""


def test_without_a_service_the_page_says_so_and_keeps_trying():
    nowhere = f"tcp/127.0.0.1:{free_loopback_port()}"
    with running_page(nowhere, first_plan_timeout_s=None, timeout_s=0.5, plan_timeout_s=0.5) as p:
        wait(lambda: "waiting for the planning service" in p.status.content, 20.0)
        assert 'data-state="waiting"' in p.status.content and p.view is None
