"""The tuning page in a real browser: `atp-service up` (the bundled store), `atp-ui up` and, for the
execute test, `atp-sim up --robot lwr4 --fast`, all real processes on loopback with explicit endpoints;
Debian's headless Chromium driven by selenium. Screenshots go to test_output/ui/.

What a person would see is checked through the page's DOM: the status line `#atp-status` (its data
attributes are set after a plan is drawn) and the widgets found by their labels.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import zenoh
from selenium.webdriver.common.keys import Keys

from atp_sim.launch import Process, endpoint, free_port, service_process, sim_process
from atp_ui.browser import PageDriver, chromium
from atp_ui.cli import READY_TEXT, up_argv
from atp_ui.page import EXECUTE_LABEL, SIM_STATUS_ID
from test_service_support import zenoh_config

ROOT = Path(__file__).resolve().parents[1]
SHOTS = ROOT / "test_output" / "ui"
Z_STEP = 0.05           # atp_ui.config.Z_SLIDER_STEP
SHOT_WINDOW = (1500, 1250)      # tall enough for the whole control panel in the screenshots


def _bin(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.exists() else name


@pytest.fixture(scope="module")
def ports():
    return {"service": free_port(), "ui_zenoh": free_port(), "http": free_port(), "sim": free_port()}


@pytest.fixture(scope="module")
def service(ports):
    with service_process(ports["service"], ROOT / "model_store") as svc:
        yield svc


@pytest.fixture(scope="module")
def ui(ports, service):
    argv = up_argv(ports["http"], connect=[endpoint(ports["service"])], listen=[endpoint(ports["ui_zenoh"])],
                   exe=_bin("atp-ui"))
    with Process(argv, READY_TEXT, "atp-ui") as proc:
        yield proc


@pytest.fixture(scope="module")
def page(ui, ports):
    with chromium(window=SHOT_WINDOW) as driver:
        p = PageDriver(driver, f"http://127.0.0.1:{ports['http']}/")
        p.open()
        yield p


@pytest.fixture(scope="module")
def health(ports, service):
    with zenoh.open(zenoh_config(connect=[endpoint(ports["service"])])) as s:
        def get() -> dict:
            for r in s.get("atp/health", timeout=5.0):
                if r.ok is not None:
                    return json.loads(r.ok.payload.to_bytes())
            raise AssertionError("no health reply")
        yield get


def test_ui_imports_no_torch_and_no_core():
    import subprocess
    code = ("import sys, atp_ui.page, atp_ui.cli, atp_ui.robot; "
            "bad = [m for m in sys.modules if m == 'torch' or m == 'atp' or m.startswith(('atp.', 'torch.', 'atp_service', 'atp_sim'))]; "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_ready_line_names_the_url(ui, ports):
    assert any(f"http://localhost:{ports['http']}/" in line for line in ui.output)


def test_page_loads_with_no_console_errors_and_nothing_from_outside(page):
    s = page.status()
    assert s["state"] == "ok" and int(s["seq"]) >= 1
    assert page.console_errors() == []
    assert page.foreign_requests() == []
    page.dismiss_notifications()
    page.screenshot(SHOTS / "loaded.png")


def test_the_controls_exist(page):
    assert page.control("model").get_attribute("value") == "lwr4-grasp/v2"
    c = page.control("c").get_attribute("value")
    assert c.startswith("0: ") and "bag_yaw_-45deg" in c          # the code's option names its demonstrations
    for label in ("z0 ★", "z1 ★", "z2 ★", "z3 ★", "z4"):          # KL per channel 1.5, 1.8, 0.96, 0.77, 0.009
        thumb = page.slider_thumb(label)
        assert float(thumb.get_attribute("aria-valuemin")) == -3.0
        assert float(thumb.get_attribute("aria-valuemax")) == 3.0
    for axis, want in zip("xyz", (0.0, -0.7, 0.2)):                # the demonstrations' goal
        assert float(page.control(f"goal {axis}").get_attribute("value")) == pytest.approx(want, abs=1e-3)
    for label in ("phase", "play", "sweep channel", "from demo"):
        assert page.control(label) is not None
    assert page.button(EXECUTE_LABEL).get_attribute("disabled") is not None    # no simulator yet
    assert page.dataset(SIM_STATUS_ID)["alive"] == "false"
    info = page.dataset("atp-model-info")["text"]
    assert "4 demonstrations drawn" in info and "lwr4" in info


def test_moving_a_slider_makes_a_new_plan(page, health):
    before = page.status()
    served = health()["plans_served"]
    page.press("z1 ★", Keys.ARROW_RIGHT, times=4)
    after = page.wait_status(lambda s: s["state"] == "ok" and
                             float(s["z"].split(",")[1]) == pytest.approx(4 * Z_STEP, abs=1e-6), 20.0,
                             "a plan for z1 = 0.2")
    assert int(after["seq"]) > int(before["seq"])
    assert after["text"] != before["text"]                              # the shown values changed
    assert after["rawGoalErrorM"] != before["rawGoalErrorM"]            # a different decode
    assert float(after["goalErrorM"]) < 1e-3
    assert health()["plans_served"] > served                            # the service planned it
    assert page.console_errors() == []


def test_an_unreachable_goal_shows_the_error_and_the_page_recovers(page):
    page.type_number("goal x", 2)
    err = page.wait_status(lambda s: s["state"] == "error", 20.0, "the error")
    assert err["code"] == "unreachable_goal"
    assert "unreachable_goal" in err["text"]
    page.screenshot(SHOTS / "unreachable_goal.png")
    page.type_number("goal x", 0)
    ok = page.wait_status(lambda s: s["state"] == "ok" and float(s["goal"].split(",")[0]) == 0.0, 20.0,
                          "a plan after the error")
    assert int(ok["seq"]) > int(err["seq"])
    assert page.console_errors() == []


def test_a_sweep_is_one_stream_query_of_seven_plans(page, health):
    served = health()["plans_served"]
    seq = int(page.status()["seq"])
    page.choose("sweep channel", "z1 ★".split()[0])
    page.wait_status(lambda s: int(s["seq"]) > seq and s["state"] == "ok", 20.0, "the plan with the sweep")
    page.wait_for(lambda: health()["plans_served"] >= served + 8, 20.0, "the plan and the 7 swept plans served")
    assert page.control("sweep channel").get_attribute("value") == "z1"
    assert page.console_errors() == []


def test_execute_on_the_simulator(page, ports):
    btn = page.button(EXECUTE_LABEL)
    assert btn.get_attribute("disabled") is not None
    sim = sim_process(ports["sim"], robot="lwr4", fast=True, extra=["--connect", endpoint(ports["ui_zenoh"])])
    with sim:
        page.wait_for(lambda: page.dataset(SIM_STATUS_ID).get("alive") == "true", 30.0, "the simulator's liveliness")
        page.wait_for(lambda: page.button(EXECUTE_LABEL).get_attribute("disabled") is None, 10.0, "the button enabled")
        page.button(EXECUTE_LABEL).click()
        done = page.wait_for(lambda: (lambda d: d if d.get("state") in ("done", "failed") else None)(
            page.dataset(SIM_STATUS_ID)), 60.0, "the execution report")
        assert done["state"] == "done", done
        assert "completed" in done["text"]
        html = page.d.execute_script(f"return document.getElementById('{SIM_STATUS_ID}').innerHTML;")
        final = float(html.split('data-final-goal-error-m="')[1].split('"')[0])
        assert final < 0.005                                  # the arm ended within 5 mm of the goal
        page.dismiss_notifications()
        page.scroll_panel_to_top()
        page.screenshot(SHOTS / "executed.png")
    page.wait_for(lambda: page.dataset(SIM_STATUS_ID).get("alive") == "false", 30.0, "the simulator gone")
    assert page.button(EXECUTE_LABEL).get_attribute("disabled") is not None
    assert page.console_errors() == []


def test_a_scene_is_planned_around_and_drawn(page, ports):
    """A scene put on atp/scene/<name> and named in the page's `scene` field: the plan keeps its clearance
    and the status says so; the screenshot shows the obstacle drawn."""
    from atp.robot.spheres import arm_spheres
    from atp.robot.kinematics import get_robot
    from atp_client import Client

    shown = page.status()
    goal = [float(v) for v in shown["goal"].split(",")]
    z = [float(v) for v in shown["z"].split(",")]
    with Client(connect=[endpoint(ports["service"])], multicast_scouting=False, timeout_s=30.0) as client:
        free = client.plan(goal, c=int(shown["c"]), z=z)
        robot = get_robot("lwr4")
        centre = arm_spheres(robot).world_centers(robot.chain.joint_transforms(free.positions[30][None]))[0, 20]
        ball = {"shape": "sphere", "center": (centre + [0.02, -0.01, 0.015]).tolist(), "radius": 0.05, "name": "ball"}
        client.session.put("atp/scene/browser_shelf", json.dumps({"obstacles": [ball]}))
        page.wait_for(lambda: client.scenes("browser_shelf"), 10.0, "the service holding the scene")
    page.type_text("scene", "browser_shelf")
    ok = page.wait_status(lambda s: s["state"] == "ok" and s.get("scenes") == "browser_shelf:1", 30.0,
                          "a plan around the scene")
    assert float(ok["minClearanceM"]) >= 0.01 and "clearance" in ok["text"]
    assert page.console_errors() == []
    page.dismiss_notifications()
    page.scroll_panel_to_top()
    page.screenshot(SHOTS / "scene.png")
    page.type_text("scene", "")
    page.wait_status(lambda s: s["state"] == "ok" and s.get("scenes") == "", 30.0, "a plan without the scene")
