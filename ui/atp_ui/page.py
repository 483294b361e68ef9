"""The latent tuning page: viser GUI controls and 3-D scene, wired to the planning service.

Every change of a control (model, c, z, goal, sweep) submits a plan request to a latest-wins lane
(atp_ui.latest); the reply redraws the hand path and the arm, and only then the status line, whose
`data-seq` (the request's number) is what the browser tests and bench/bench_ui.py watch for. The
simulator lane executes the current plan on `atp-sim` when one is alive for the model's robot
(liveliness `<prefix>/alive/sim/<robot>`).
"""

from __future__ import annotations

import html
import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import viser
import zenoh

from atp_client import Client, sim
from atp_client.errors import AtpClientError, ServiceError
from atp_client.plan import Plan

from atp_ui import config as C
from atp_ui.arm import ArmDrawing
from atp_ui.camera import chain_reach_m, default_camera
from atp_ui.kinematics import box_edges, grid_segments, matrix_wxyz, segments, wxyz_matrix
from atp_ui.latest import LatestWins
from atp_ui.obstacles import draw_obstacles
from atp_ui.ribbon import HandPathRibbon, add_band
from atp_ui.robot import PageRobot

log = logging.getLogger("atp_ui.page")

STATUS_ID = "atp-status"
SIM_STATUS_ID = "atp-sim-status"
MODEL_INFO_ID = "atp-model-info"
EXECUTE_LABEL = "Execute on simulator"
MODEL_RETRY_S = 1.0             # until the first model list arrives
MODELS_REFRESH_S = 5.0          # then: new versions the service loaded appear in the model selector
# Until a model is shown: looking at the arm and the paper's workspace from the side. Then the camera
# comes from the model's demonstrations (or its first plan) and its arm's reach (atp_ui.camera).
CAMERA_POSITION_M = (1.05, 0.25, 0.8)
CAMERA_LOOK_AT_M = (0.0, -0.35, 0.3)


@dataclass(frozen=True)
class PlanRequest:
    """What one plan query asks for: goal (3,) m, c index, z (Z,), the model version, and the name of a
    scene published on <prefix>/scene/<name> whose obstacles the plan goes around (None: no scene)."""

    model: str
    version: int
    goal: tuple[float, float, float]
    c: int
    z: tuple[float, ...]
    scene: str | None = None
    orientation: tuple[float, float, float, float] | None = None   # the hand at the end, (x, y, z, w) (ROS order)
    free_yaw: bool = False            # only the hand's z axis along the orientation's, turning about it free

    def constraints(self) -> dict:
        out = {} if self.scene is None else {"scene": self.scene}
        if self.orientation is not None:
            x, y, z, w = self.orientation
            if self.free_yaw:
                out["goal_axis"] = {"axis": [0.0, 0.0, 1.0], "direction": wxyz_matrix((w, x, y, z))[:, 2].tolist()}
            else:
                out["goal_orientation"] = {"quaternion": list(self.orientation)}
        return out


@dataclass(frozen=True)
class SweepRequest:
    base: PlanRequest
    channel: int


@dataclass
class PlanOutcome:
    """A plan, its round trip, and the obstacles of the scenes it was checked against when those changed
    since the last drawn (None: unchanged, nothing to redraw)."""

    plan: Plan
    round_trip_ms: float
    obstacles: list[dict] | None = None


def scene_refs(plan: Plan) -> tuple:
    """((name, version, source), ...) of the scenes a plan was checked against: what is drawn changes
    exactly when this does."""
    return tuple((str(s["name"]), int(s["version"]), str(s["source"])) for s in plan.scenes)


@dataclass
class ModelView:
    """What the page shows of one model version."""

    name: str
    version: int
    detail: dict
    robot: PageRobot
    codes: int
    channels: int
    region_box: np.ndarray                       # (3, 2) m
    demos: list[dict] = field(default_factory=list)


def region_of(detail: dict) -> dict:
    """The version's goal region: the service's (it includes the fallback for old models), else the
    manifest's, else {} (drawn as the paper's workspace box)."""
    return detail.get("goal_region") or detail["manifest"].get("goal_region") or {}


def region_box(manifest: dict) -> np.ndarray:
    """The goal region box (3, 2) m of a manifest (or a region dict under "goal_region"); the paper's
    workspace box when there is none."""
    region = manifest.get("goal_region") or {}
    box = region.get("box_m")
    return np.asarray(box if box is not None else C.PAPER_WORKSPACE_BOX_M, dtype=np.float64)


def code_labels(manifest: dict, k: int) -> list[str]:
    """One dropdown option per discrete code: its index and the demonstrations the model put on it."""
    labels = (manifest.get("demonstrations") or {}).get("labels") or []
    codes = manifest.get("demo_codes") or (manifest.get("metrics") or {}).get("demo_codes") or []
    out = []
    for c in range(k):
        users = [labels[i] if i < len(labels) else f"demo {i}" for i, dc in enumerate(codes) if dc == c]
        out.append(f"{c}: {', '.join(users)}" if users else f"{c}: (no demonstration)")
    return out


def channel_kl(manifest: dict, z: int) -> list[float | None]:
    kl = (manifest.get("metrics") or {}).get("kl_per_channel") or []
    return [float(kl[i]) if i < len(kl) else None for i in range(z)]


def interpolate(plan: Plan, phase: float) -> np.ndarray:
    """The plan's joints (D,) at phase in [0, 1] of its duration (linear between waypoints)."""
    t = float(np.clip(phase, 0.0, 1.0)) * float(plan.time_from_start[-1])
    return np.array([np.interp(t, plan.time_from_start, plan.positions[:, j]) for j in range(plan.positions.shape[1])])


class TuningPage:
    def __init__(self, server: viser.ViserServer, client: Client, cfg: C.UiConfig):
        self.server, self.client, self.cfg = server, client, cfg
        self.view: ModelView | None = None
        self.plan: Plan | None = None
        self.plan_seq = 0
        self._lock = threading.RLock()
        self._quiet = threading.local()        # set while the page itself moves a control
        self._closed = threading.Event()
        self._arm: ArmDrawing | None = None
        self._region = None
        self._model_controls: list = []
        self._z_sliders: list = []
        self._ghosts: list = []
        self._sweep_lines: list = []
        self._obstacle_nodes: list = []
        self._path = None
        self._executed = None
        self._sims: set[str] = set()
        self._executing = False
        self._sim_result: tuple[str, str] | None = None      # (state, html) of the last execution
        self.obstacles: list[dict] = []         # the obstacles drawn: those of the shown plan's scenes
        self._drawn_scenes: tuple = ()           # scene_refs of the plan whose obstacles are drawn
        self._camera_from_plan = False           # the model has no demonstrations: its first plan sets the camera
        self._plans = LatestWins(self._run_plan, self._show_plan, name="atp-ui-plan")
        self._sweeps = LatestWins(self._run_sweep, self._show_sweep, name="atp-ui-sweep")
        self._build_static()
        self._sim_sub = client.session.liveliness().declare_subscriber(
            f"{client.prefix}/alive/sim/*", self._on_sim_alive, history=True)
        self._player = threading.Thread(target=self._play_loop, name="atp-ui-play", daemon=True)
        self._player.start()
        self._connector = threading.Thread(target=self._connect_loop, name="atp-ui-connect", daemon=True)
        self._connector.start()

    # --- set-up ------------------------------------------------------------------------------------
    def _build_static(self) -> None:
        s, g = self.server.scene, self.server.gui
        # No share button: it opens a public tunnel through viser's servers; the page stays where --host puts it.
        g.configure_theme(control_width="large", show_share_button=False)
        s.set_up_direction("+z")
        # Shadows render the scene again per light cascade every frame: on a machine without a GPU
        # (software WebGL) that was most of a frame's time. The hand paths carry the depth cues instead.
        s.configure_default_lights(enabled=True, cast_shadow=False)
        # No image-based lighting: without a GPU (software WebGL) it was a third of a frame's time; the toon
        # arm is lit by the default lights (atp_ui.arm).
        s.configure_environment_map(None)
        self.server.initial_camera.position = CAMERA_POSITION_M
        self.server.initial_camera.look_at = CAMERA_LOOK_AT_M
        # The floor grid as plain lines: viser's grid shades every pixel of its plane (~8 ms a frame in
        # software WebGL here); lines cost only the pixels they cover.
        grid, section = grid_segments(C.GRID_HALF_SIZE_M, C.GRID_CELL_M, C.GRID_SECTION_M)
        colors = np.where(section[:, None, None], np.array(C.COLOR_GRID_SECTION, np.uint8),
                          np.array(C.COLOR_GRID_CELL, np.uint8)) * np.ones((1, 2, 1), np.uint8)
        self._grid = s.add_line_segments("/grid", grid, colors, thickness=C.GRID_THICKNESS_PX, thickness_units="screen")
        g.add_markdown("**atp · latent tuning**: pick a motion type `c`, shape it with `z`, drag the goal.")
        self.status = g.add_html(self._status_html(0, "waiting", "waiting for the planning service ..."))
        self.model_info = g.add_html(f'<div id="{MODEL_INFO_ID}"></div>')
        with g.add_folder("Model"):
            self.model_dd = g.add_dropdown("model", ["(none)"], initial_value="(none)")
        self.model_dd.on_update(lambda _: self._quiet_guard(self._on_model_choice))
        self.latent_folder = g.add_folder("Motion: c and z")
        with g.add_folder("Goal (m, base frame)"):
            self.goal_fields = [g.add_number(f"goal {a}", 0.0, step=C.GOAL_STEP_M) for a in "xyz"]
            self.orient_cb = g.add_checkbox("orientation", False, hint="the hand ends in the goal handle's orientation "
                                            "(turn it by its rings)")
            self.free_yaw_cb = g.add_checkbox("free yaw", False, hint="only the hand's z axis along the handle's; "
                                              "turning about it is free")
        for f in self.goal_fields:
            f.on_update(lambda _: self._quiet_guard(self._on_goal_fields))
        self.orient_cb.on_update(lambda _: self._quiet_guard(self._on_orientation_toggle))
        self.free_yaw_cb.on_update(lambda _: self._quiet_guard(self.request_plan))
        with g.add_folder("Obstacles"):
            self.scene_field = g.add_text("scene", "", hint="plan around the obstacles put on "
                                          f"{self.client.prefix}/scene/<name> (empty: none but the service's own)")
        self.scene_field.on_update(lambda _: self._quiet_guard(self.request_plan))
        with g.add_folder("Playback and sweep"):
            self.phase = g.add_slider("phase", 0.0, 1.0, 0.01, 1.0, hint="where in the plan the arm is shown")
            self.play = g.add_checkbox("play", False)
            self.sweep_dd = g.add_dropdown("sweep channel", ["off"], initial_value="off",
                                           hint=f"ghost paths of one channel at {list(C.SWEEP_VALUES)}")
        self.phase.on_update(lambda _: self._show_arm())
        self.sweep_dd.on_update(lambda _: self._quiet_guard(self.request_plan))
        with g.add_folder("Simulator"):
            self.execute_btn = g.add_button(EXECUTE_LABEL, disabled=True,
                                            hint="runs the current plan on atp-sim (disabled: none alive)")
            self.sim_status = g.add_html(f'<div id="{SIM_STATUS_ID}" data-state="none">no simulator alive</div>')
        self.execute_btn.on_click(lambda _: self._on_execute())
        self.goal_handle = s.add_transform_controls("/goal", scale=0.12, position=(0.0, -0.7, 0.2))
        self.goal_handle.on_update(lambda _: self._quiet_guard(self._on_goal_drag))
        # The plan's hand path moves by bone poses, drawn in the same browser frame as the arm (atp_ui.ribbon).
        self._path = HandPathRibbon(s, "/plan/path", C.COLOR_PLAN, C.PATH_HALF_WIDTH_M, material=C.ARM_MATERIAL)

    def _connect_loop(self) -> None:
        """List the service's models (retrying until one answers) and show the default one; then keep
        the model list current (the service loads new versions while it runs)."""
        while not self._closed.is_set():
            try:
                reply = self.client.models(timeout_s=self.cfg.plan_timeout_s)
                if reply.get("models"):
                    self._set_models(reply)
                elif self.view is None:
                    self._set_status(0, "waiting", "the service has no model loaded yet")
            except AtpClientError as e:
                if self.view is None:
                    self._set_status(0, "waiting", f"waiting for the planning service: {e}")
            self._closed.wait(MODEL_RETRY_S if self.view is None else MODELS_REFRESH_S)

    def _set_models(self, reply: dict) -> None:
        options, default = [], None
        for m in reply["models"]:
            for v in sorted(m["versions"], reverse=True):
                options.append(f"{m['name']}/v{v}")
            if m.get("default"):
                default = f"{m['name']}/v{max(m['versions'])}"
        first = self.view is None
        if not first and tuple(options) == tuple(self.model_dd.options):
            return
        self._quiet.on = True
        try:
            current = self.model_dd.value
            self.model_dd.options = options
            self.model_dd.value = (default or options[0]) if first or current not in options else current
        finally:
            self._quiet.on = False
        if first or self.model_dd.value != current:
            self.select_model(self.model_dd.value)

    # --- model -------------------------------------------------------------------------------------
    def _on_model_choice(self) -> None:
        if self.model_dd.value not in ("(none)", None):
            self.select_model(self.model_dd.value)

    def select_model(self, choice: str) -> None:
        name, v = choice.rsplit("/v", 1)
        try:
            detail = self.client.model_detail(name, int(v), timeout_s=self.cfg.plan_timeout_s)
            robot = PageRobot.load(self.client, detail)
        except (AtpClientError, RuntimeError, ValueError, OSError, SyntaxError) as e:   # lxml's parse errors are SyntaxErrors
            self._set_status(self.plan_seq, "error", f"cannot load {choice}: {e}", code="model")
            return
        manifest = detail["manifest"]
        cfg = manifest["model"]
        view = ModelView(name=name, version=int(v), detail=detail, robot=robot,
                         codes=int(cfg["latent_discrete"]), channels=int(cfg["latent_continuous"]),
                         region_box=region_box({"goal_region": region_of(detail)}),
                         demos=detail.get("demonstrations") or [])
        with self._lock:
            old, self.view, self.plan = self.view, view, None
        if old is not None:
            old.robot.close()
        self._draw_model(view)
        self._build_latent_controls(view)
        self.request_plan()

    def _draw_model(self, view: ModelView) -> None:
        s = self.server.scene
        if self._arm is not None:
            self._arm.remove()
        self._arm = ArmDrawing(s, view.robot.urdf, view.robot.joint_names, root="/robot")
        home = view.detail.get("home") or view.detail["manifest"].get("home")
        self._arm.pose(home if home is not None else np.zeros(len(view.robot.joint_names)))
        box = view.region_box
        centre = box.mean(axis=1).astype(np.float32)
        self._region = s.add_line_segments("/region", box_edges(box) - centre, C.COLOR_REGION,
                                           thickness=C.REGION_THICKNESS_PX, thickness_units="screen",
                                           position=tuple(centre))
        points = region_of(view.detail).get("points_m")
        if points:
            s.add_point_cloud("/region/points", np.asarray(points, np.float32) - box.mean(axis=1).astype(np.float32),
                              C.COLOR_REGION, point_size=0.004, point_shape="circle")
        for h in self._ghosts:
            h.remove()
        self._ghosts = []
        for i, d in enumerate(view.demos):
            color = C.COLOR_DEMO_BY_CODE[(d["c"] or 0) % len(C.COLOR_DEMO_BY_CODE)]
            pale = tuple(int(255 - 0.45 * (255 - ch)) for ch in color)
            self._ghosts.append(add_band(s, f"/demos/{i}", d["ee_positions_m"], pale, C.GHOST_HALF_WIDTH_M,
                                         material=C.ARM_MATERIAL))
        if self._executed is not None:
            self._executed.remove()
            self._executed = None
        self._clear_sweep()
        goal = np.asarray(view.demos[0]["ee_positions_m"][-1]) if view.demos else box.mean(axis=1)
        self.set_goal(goal, request=False)
        if view.demos:
            self.set_camera(view, np.concatenate([np.asarray(d["ee_positions_m"], np.float64) for d in view.demos]))
        else:
            self.set_camera(view, box_edges(box).reshape(-1, 3))
        self._camera_from_plan = not view.demos
        notes = [f"robot <b>{html.escape(view.robot.name)}</b>, {view.codes} codes, {view.channels} z channels"]
        notes.append(f"{len(view.demos)} demonstrations drawn" if view.demos else
                     f"demonstrations not drawn: {html.escape(view.detail.get('demonstrations_note') or '')}")
        region = region_of(view.detail)
        notes.append(f"goal region: {html.escape(str(region.get('source') or 'the paper workspace box'))}"
                     if "goal_region" not in view.detail["manifest"] else "goal region: the model's own")
        self.model_info.content = (f'<div id="{MODEL_INFO_ID}" style="font-size:0.85em;line-height:1.4">'
                                   + "<br>".join(notes) + "</div>")
        self._update_execute_button()

    def set_camera(self, view: ModelView, points) -> None:
        """The default camera on hand points (N, 3) m of the model's arm (atp_ui.camera): where a new
        connection starts and where "Reset View" returns (viser leaves the cameras of the browsers
        already connected where their users put them)."""
        position, look_at = default_camera(points, chain_reach_m(view.robot.fk))
        self.server.initial_camera.position = tuple(float(v) for v in position)
        self.server.initial_camera.look_at = tuple(float(v) for v in look_at)

    def _build_latent_controls(self, view: ModelView) -> None:
        for h in self._model_controls:
            h.remove()
        g = self.server.gui
        manifest = view.detail["manifest"]
        kl = channel_kl(manifest, view.channels)
        with self.latent_folder:
            self.c_dd = g.add_dropdown("c", code_labels(manifest, view.codes), hint="motion type: the discrete code")
            demo_opts = ["-"] + [f"{i}: {d['label']}" for i, d in enumerate(view.demos) if d["z"] is not None]
            self.demo_dd = g.add_dropdown("from demo", demo_opts, initial_value="-",
                                          hint="set c and z to a demonstration's latent code")
            self._z_sliders = []
            for i in range(view.channels):
                informative = kl[i] is not None and kl[i] > C.INFORMATIVE_KL_NATS
                label = f"z{i} ★" if informative else f"z{i}"
                hint = (f"KL {kl[i]:.2f} nats: " + ("informative" if informative else "carries little")
                        if kl[i] is not None else "no KL in the manifest")
                self._z_sliders.append(g.add_slider(label, -C.Z_SLIDER_RANGE, C.Z_SLIDER_RANGE, C.Z_SLIDER_STEP,
                                                    0.0, hint=hint))
        self._model_controls = [self.c_dd, self.demo_dd, *self._z_sliders]
        self.c_dd.on_update(lambda _: self._quiet_guard(self.request_plan))
        self.demo_dd.on_update(lambda _: self._quiet_guard(self._on_demo_choice))
        for sl in self._z_sliders:
            sl.on_update(lambda _: self._quiet_guard(self.request_plan))
        self._quiet.on = True
        try:
            self.sweep_dd.options = ["off"] + [f"z{i}" for i in range(view.channels)]
            self.sweep_dd.value = "off"
        finally:
            self._quiet.on = False

    def _on_demo_choice(self) -> None:
        view = self.view
        if view is None or self.demo_dd.value == "-":
            return
        d = view.demos[int(self.demo_dd.value.split(":", 1)[0])]
        self._quiet.on = True
        try:
            self.c_dd.value = self.c_dd.options[d["c"]]
            for sl, v in zip(self._z_sliders, d["z"]):
                sl.value = float(np.clip(round(v / C.Z_SLIDER_STEP) * C.Z_SLIDER_STEP, -C.Z_SLIDER_RANGE,
                                         C.Z_SLIDER_RANGE))
        finally:
            self._quiet.on = False
        self.request_plan()

    # --- goal --------------------------------------------------------------------------------------
    def set_goal(self, goal, request: bool = True) -> None:
        goal = np.asarray(goal, dtype=np.float64)
        self._quiet.on = True
        try:
            for f, v in zip(self.goal_fields, goal):
                f.value = round(float(v), 4)
            self.goal_handle.position = tuple(goal)
        finally:
            self._quiet.on = False
        if request:
            self.request_plan()

    def _on_orientation_toggle(self) -> None:
        """Orientation on: the handle takes the shown plan's final hand orientation, so the plan starts from
        where the decoder ends (then its rings turn it)."""
        if self.orient_cb.value and self.plan is not None and self.view is not None:
            pose = self.view.robot.fk.poses(np.asarray(self.plan.positions)[-1])
            self._quiet.on = True
            try:
                self.goal_handle.wxyz = tuple(matrix_wxyz(pose[:3, :3]))
            finally:
                self._quiet.on = False
        self.request_plan()

    def _on_goal_drag(self) -> None:
        p = np.asarray(self.goal_handle.position, dtype=np.float64)
        self._quiet.on = True
        try:
            for f, v in zip(self.goal_fields, p):
                f.value = round(float(v), 4)
        finally:
            self._quiet.on = False
        self.request_plan()

    def _on_goal_fields(self) -> None:
        self._quiet.on = True
        try:
            self.goal_handle.position = tuple(float(f.value) for f in self.goal_fields)
        finally:
            self._quiet.on = False
        self.request_plan()

    def _quiet_guard(self, fn) -> None:
        if not getattr(self._quiet, "on", False):
            fn()

    # --- planning ----------------------------------------------------------------------------------
    def current_request(self) -> PlanRequest | None:
        view = self.view
        if view is None or not self._z_sliders:
            return None
        c = int(str(self.c_dd.value).split(":", 1)[0])
        scene = str(self.scene_field.value).strip() or None
        orientation = None
        if self.orient_cb.value:
            w, x, y, z = (float(v) for v in self.goal_handle.wxyz)
            orientation = (x, y, z, w)
        return PlanRequest(model=view.name, version=view.version,
                           goal=tuple(float(f.value) for f in self.goal_fields), c=c,
                           z=tuple(float(s.value) for s in self._z_sliders), scene=scene, orientation=orientation,
                           free_yaw=bool(self.free_yaw_cb.value))

    def request_plan(self) -> int | None:
        """Send a plan query for the controls' current state (latest wins); a sweep too when one is on."""
        req = self.current_request()
        if req is None:
            return None
        seq = self._plans.submit(req)
        if self.sweep_dd.value != "off":
            self._sweeps.submit(SweepRequest(base=req, channel=int(self.sweep_dd.value[1:])))
        else:
            self._clear_sweep()
        return seq

    def _run_plan(self, req: PlanRequest) -> PlanOutcome:
        t0 = time.perf_counter()
        plan = self.client.plan(req.goal, c=req.c, z=req.z, model=req.model, version=req.version,
                                timeout_s=self.cfg.plan_timeout_s, **req.constraints())
        out = PlanOutcome(plan=plan, round_trip_ms=(time.perf_counter() - t0) * 1e3)
        refs = scene_refs(plan)
        if refs != self._drawn_scenes:
            out.obstacles = self._scene_obstacles(refs)
        return out

    def _scene_obstacles(self, refs: tuple) -> list[dict]:
        """The obstacles of the scenes refs names, from the service's atp/scenes (one query). A scene the
        service no longer holds at that version (a newer put arrived meanwhile) is drawn as it is now."""
        if not refs:
            return []
        held = self.client.scenes(timeout_s=self.cfg.plan_timeout_s)
        out: list[dict] = []
        for name, _, source in refs:
            for sc in held:
                if sc["name"] == name and sc["source"] == source:
                    out.extend(sc["obstacles"])
                    break
        return out

    def _show_plan(self, seq: int, req: PlanRequest, out: PlanOutcome | Exception) -> None:
        view = self.view
        if view is None or (req.model, req.version) != (view.name, view.version):
            return                              # a reply for a model no longer shown
        if isinstance(out, Exception):
            code = out.code if isinstance(out, ServiceError) else type(out).__name__
            msg = out.message if isinstance(out, ServiceError) else str(out)
            shown = f"still showing plan #{self.plan_seq}" if self.plan is not None else "no plan shown"
            self._set_status(seq, "error", f"{msg} ({shown})", code=code)
            self.server.flush()
            return
        plan = out.plan
        path = view.robot.hand_path(plan.positions)
        with self._lock:
            self.plan, self.plan_seq = plan, seq
        if self._camera_from_plan:
            self._camera_from_plan = False
            self.set_camera(view, path)
        # One message window, status last, sent now (viser otherwise holds outgoing messages up to 1/60 s).
        with self.server.atomic():
            if out.obstacles is not None:
                self.set_obstacles(out.obstacles)
                self._drawn_scenes = scene_refs(plan)
            self._path.set(path)
            self._show_arm()
            self._set_status(seq, "ok", self._plan_text(seq, plan, out.round_trip_ms), plan=plan,
                             round_trip_ms=out.round_trip_ms)
        self.server.flush()

    def _plan_text(self, seq: int, plan: Plan, round_trip_ms: float) -> str:
        t = plan.timing_ms
        z = ", ".join(f"{v:+.2f}" for v in plan.z)
        return (f"<b>Plan #{seq}</b> {html.escape(plan.model)}/v{plan.model_version} · c = {plan.c} · z = [{z}]<br>"
                f"goal error: raw <b>{plan.raw_goal_error_m * 1e3:.1f} mm</b> · projected "
                f"<b>{plan.goal_error_m * 1e3:.4f} mm</b><br>"
                f"latency: round trip <b>{round_trip_ms:.1f} ms</b> · service "
                f"{t.get('decode', 0) + t.get('project', 0):.2f} ms planning, {t.get('queue', 0):.2f} ms queued · "
                f"{plan.duration_s:.2f} s motion{self._obstacle_text(plan)}{self._orientation_text(plan)}")

    @staticmethod
    def _orientation_text(plan: Plan) -> str:
        if plan.goal_orientation_error_rad is None:
            return ""
        kind = "axis (free yaw)" if plan.goal_orientation and "axis" in plan.goal_orientation else "orientation"
        return (f"<br>hand {kind}: raw <b>{plan.raw_goal_orientation_error_rad * 1e3:.1f} mrad</b> · projected "
                f"<b>{plan.goal_orientation_error_rad * 1e3:.3f} mrad</b>")

    @staticmethod
    def _obstacle_text(plan: Plan) -> str:
        if plan.min_clearance_m is None:
            return ""
        scenes = ", ".join(f"{html.escape(s['name'])} v{int(s['version'])}" for s in plan.scenes) or "none"
        return (f"<br>obstacles: {sum(int(s['obstacles']) for s in plan.scenes)} from scenes ({scenes}) · "
                f"clearance <b>{plan.min_clearance_m * 1e3:.1f} mm</b> · avoidance: {html.escape(str(plan.avoidance))}")

    def _set_status(self, seq: int, state: str, text: str, code: str | None = None, plan: Plan | None = None,
                    round_trip_ms: float | None = None) -> None:
        self.status.content = self._status_html(seq, state, text, code, plan, round_trip_ms)

    @staticmethod
    def _status_html(seq: int, state: str, text: str, code: str | None = None, plan: Plan | None = None,
                     round_trip_ms: float | None = None) -> str:
        attrs = {"id": STATUS_ID, "data-seq": str(seq), "data-state": state}
        if code is not None:
            attrs["data-code"] = code
        if plan is not None:
            attrs.update({"data-c": str(plan.c), "data-z": ",".join(f"{v:.4f}" for v in plan.z),
                          "data-goal": ",".join(f"{v:.4f}" for v in plan.goal),
                          "data-raw-goal-error-m": f"{plan.raw_goal_error_m:.6g}",
                          "data-goal-error-m": f"{plan.goal_error_m:.6g}",
                          "data-orientation-error-rad": ("" if plan.goal_orientation_error_rad is None
                                                         else f"{plan.goal_orientation_error_rad:.6g}"),
                          "data-scenes": ",".join(f"{sc['name']}:{int(sc['version'])}" for sc in plan.scenes)})
            if plan.min_clearance_m is not None:
                attrs["data-min-clearance-m"] = f"{plan.min_clearance_m:.6g}"
        if round_trip_ms is not None:
            attrs["data-round-trip-ms"] = f"{round_trip_ms:.3f}"
        a = " ".join(f'{k}="{html.escape(v, quote=True)}"' for k, v in attrs.items())
        if state == "error":
            body = (f'<span style="color:#c62828"><b>Plan #{seq} refused: {html.escape(code or "error")}</b></span>'
                    f"<br>{html.escape(text)}")
        elif state == "ok":
            body = text                      # built by _plan_text, values escaped there
        else:
            body = html.escape(text)
        return f'<div {a} style="font-size:0.85em;line-height:1.4">{body}</div>'

    # --- sweep -------------------------------------------------------------------------------------
    def _run_sweep(self, req: SweepRequest) -> list[Plan]:
        b = req.base
        return list(self.client.plans(b.goal, c=b.c, z=b.z, z_channel=req.channel, z_values=C.SWEEP_VALUES,
                                      model=b.model, version=b.version, skip_errors=True,
                                      timeout_s=self.cfg.plan_timeout_s, **b.constraints()))

    def _show_sweep(self, seq: int, req: SweepRequest, out: list[Plan] | Exception) -> None:
        view = self.view
        if view is None or isinstance(out, Exception) or self.sweep_dd.value == "off":
            return
        self._clear_sweep()
        s = self.server.scene
        for p in sorted(out, key=lambda p: p.index):
            self._sweep_lines.append(add_band(s, f"/sweep/{p.index}", view.robot.hand_path(p.positions), C.COLOR_SWEEP,
                                              C.GHOST_HALF_WIDTH_M, material=C.ARM_MATERIAL))

    def _clear_sweep(self) -> None:
        for h in self._sweep_lines:
            h.remove()
        self._sweep_lines = []

    # --- obstacles ---------------------------------------------------------------------------------
    def set_obstacles(self, obstacles: list[dict]) -> None:
        """Draw obstacles (the wire's `constraints.obstacles` format), replacing those drawn: the page
        draws those of the shown plan's scenes (the service's own and the one named in `scene`)."""
        for h in self._obstacle_nodes:
            h.remove()
        self.obstacles = list(obstacles)
        self._obstacle_nodes = draw_obstacles(self.server.scene, self.obstacles)

    # --- the arm -----------------------------------------------------------------------------------
    def _show_arm(self) -> None:
        with self._lock:
            plan, view, arm = self.plan, self.view, self._arm
        if plan is None or view is None or arm is None:
            return
        arm.pose(interpolate(plan, float(self.phase.value)))

    def _play_loop(self) -> None:
        period = 1.0 / C.PLAYBACK_HZ
        while not self._closed.wait(period):
            plan = self.plan
            if not self.play.value or plan is None:
                continue
            step = period / max(float(plan.time_from_start[-1]), 1e-3)
            nxt = float(self.phase.value) + step
            self.phase.value = round(nxt if nxt <= 1.0 else 0.0, 4)

    # --- the simulator -----------------------------------------------------------------------------
    def _on_sim_alive(self, sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._sims.add(name)
            else:
                self._sims.discard(name)
        self._update_execute_button()

    def _update_execute_button(self) -> None:
        view = self.view
        with self._lock:
            alive = view is not None and view.robot.name in self._sims
            busy = self._executing
            result = self._sim_result
        self.execute_btn.disabled = not alive or busy
        robot = html.escape(view.robot.name) if view is not None else "-"
        if busy:
            state, text = "running", f"executing plan #{self.plan_seq} on the simulated {robot} ..."
        elif result is not None:
            state, text = result
        else:
            state, text = ("alive", f"simulator <b>{robot}</b> alive") if alive else \
                ("none", f"no simulator alive for robot {robot}")
        if not alive and not busy:
            text += "<br>(execute needs <code>atp-sim up --robot ...</code> reachable)"
        self.sim_status.content = (f'<div id="{SIM_STATUS_ID}" data-state="{state}" data-alive="{str(alive).lower()}" '
                                   f'style="font-size:0.85em;line-height:1.4">{text}</div>')

    def _on_execute(self) -> None:
        with self._lock:
            plan, view = self.plan, self.view
            if plan is None or view is None or self._executing:
                return
            self._executing = True
            self._sim_result = None
        self._update_execute_button()
        threading.Thread(target=self._execute, args=(plan, view), name="atp-ui-execute", daemon=True).start()

    def _execute(self, plan: Plan, view: ModelView) -> None:
        session, prefix, robot = self.client.session, self.client.prefix, view.robot.name
        try:
            state = sim.state(session, prefix, robot)
            note = ""
            if np.max(np.abs(np.asarray(state.positions) - plan.positions[0])) > C.START_TOLERANCE_RAD:
                sim.reset(session, prefix, robot, positions=plan.positions[0])
                note = " (arm reset to the plan's start first)"
            report = sim.execute(session, prefix, robot, plan,
                                 timeout=float(plan.time_from_start[-1]) + C.EXECUTE_TIMEOUT_MARGIN_S)
            order = [report.joint_names.index(n) for n in view.robot.joint_names]
            executed = np.asarray(report.executed.positions)[:, order]
            if self._executed is not None:
                self._executed.remove()
            self._executed = self.server.scene.add_line_segments(
                "/executed", segments(view.robot.hand_path(executed)), C.COLOR_EXECUTED,
                thickness=C.PATH_THICKNESS_PX, thickness_units="screen")
            result = ("done", f'<span data-status="{html.escape(report.status)}" '
                              f'data-final-goal-error-m="{report.final_goal_error_m:.6g}">executed: '
                              f"<b>{html.escape(report.status)}</b>{note}, final goal error "
                              f"<b>{report.final_goal_error_m * 1e3:.2f} mm</b>, tracking RMS "
                              f"{max(report.tracking_rms_rad):.1e} rad</span>")
        except (AtpClientError, ValueError) as e:
            result = ("failed", f"execution failed: {html.escape(str(e))}")
        with self._lock:
            self._executing = False
            self._sim_result = result
        self._update_execute_button()

    # --- lifecycle ---------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the page's threads; call before closing the client's session."""
        self._closed.set()
        self._connector.join(self.cfg.plan_timeout_s + 1.0)
        self._player.join(1.0)
        self._plans.close()
        self._sweeps.close()
        self._sim_sub.undeclare()
        if self.view is not None:
            self.view.robot.close()
