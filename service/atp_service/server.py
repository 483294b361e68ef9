"""The zenoh adapter: queryables for plan, encode, models and health, a liveliness token, clean shutdown.

Only this module touches zenoh. Each handler reads the query (selector parameters or a JSON / msgpack
payload), validates it against the wire models, and either replies at once (errors, models, health,
encode) or queues a job for a batcher, whose sink replies and finalizes the query. Plans go to one of
two batchers (lanes, each its own worker thread): with obstacles, or without, so that a slow plan
around obstacles never holds up a plain one.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import torch
import zenoh
from pydantic import ValidationError

from atp.errors import AtpError, InvalidArgumentError
from atp_client import codec
from atp_client.codec import WireFormatError
from atp_client.wire import (DEFAULT_PREFIX, EncodeQuery, HealthReply, ModelDetailQuery, ModelDetailReply,
                             ModelFileQuery, ModelInfo, ModelsReply, PlanQuery, RefusedModel, SceneInfo, ScenesQuery,
                             ScenesReply, alive_key,
                             instance_key, key, scene_key)
from atp_client.zconfig import ZenohSettings

from atp_service import assets
from atp_service.batcher import Batcher, Job, ServiceStopping
from atp_service.encoding import encode_payload
from atp_service.registry import ModelRegistry
from atp_service.scenes import SceneStore, load_scene_file
from atp_service.translate import encode_reply, expand, plan_reply

log = logging.getLogger("atp_service.server")

ENDPOINTS = ("plan", "encode", "models", "health", "model", "model/file", "scenes")
# Selector parameters of `model` and `model/file` (codec.parse_parameters' table format).
_MODEL_PARAMS = {"model": ("str", ("model",)), "version": ("int", ("version",)), "format": ("str", ("format",)),
                 "path": ("str", ("path",))}
_SCENES_PARAMS = {"name": ("str", ("name",)), "format": ("str", ("format",))}
OCTET_STREAM = "application/octet-stream"


@dataclass(frozen=True)
class ServiceConfig:
    """store: the model store folder; prefix: key prefix; reload_interval_s: how often the store is
    rescanned; batch_window_s: how long the batcher waits for more requests (0: whatever is queued);
    drain_timeout_s: how long shutdown keeps answering queued plans."""

    store: Path
    prefix: str = DEFAULT_PREFIX
    instance_id: str | None = None
    default_model: str | None = None
    reload_interval_s: float = 1.0
    max_batch: int = 64
    batch_window_s: float = 0.0
    drain_timeout_s: float = 5.0
    torch_threads: int = 1
    # Python hands the GIL over every this many seconds (default 5 ms): shorter lets zenoh's callback
    # threads take in new queries while the batcher plans, so they join the next batch sooner.
    gil_switch_interval_s: float = 0.005
    # Service-wide scenes (atp-service up --scene [MODEL=]FILE): model name (None: every model) -> JSON file.
    scene_files: tuple[tuple[str | None, Path], ...] = ()


class _QuerySink:
    """Replies to one plan query from the batcher; finalizes the query when the job is done."""

    def __init__(self, service: "PlanningService", query: zenoh.Query, reply_key: str, fmt: str, job_entry, reqs,
                 scenes=()):
        self.service, self.query, self.reply_key, self.fmt = service, query, reply_key, fmt
        self.entry, self.reqs, self.scenes = job_entry, reqs, scenes

    def result(self, index, result, timing_ms):
        body = plan_reply(result, self.reqs[index], self.entry, index, len(self.reqs), self.service.instance_id,
                          timing_ms, self.scenes)
        data, enc = encode_payload(body, self.fmt)
        self.service._reply(self.query, self.reply_key, data, enc)
        self.service.plans_served += 1

    def error(self, index, error):
        self.service._reply_error(self.query, error, index=index if len(self.reqs) > 1 else None)

    def done(self):
        self.query.drop()


class PlanningService:
    def __init__(self, zenoh_settings: ZenohSettings, config: ServiceConfig):
        self.zenoh_settings = zenoh_settings
        self.config = config
        self.instance_id = config.instance_id or uuid.uuid4().hex[:12]
        self.registry = ModelRegistry(config.store, default_model=config.default_model)
        # Read at construction, so a bad scene file fails `atp-service up` before it serves.
        self.scenes = SceneStore({model: load_scene_file(path) for model, path in config.scene_files})
        self._scene_subscriber = None
        # Two lanes, each its own worker: plans without obstacles (about a millisecond) are never queued
        # behind plans around obstacles (tens of ms, up to ~1.5 s for one that escalates or is refused).
        self.batcher: Batcher | None = None
        self.obstacle_batcher: Batcher | None = None
        self.session: zenoh.Session | None = None
        self._queryables: list = []
        self._token = None
        self._started_s = time.monotonic()
        self._stopping = False
        self._stop_lock = threading.Lock()
        self.plans_served = 0
        self.errors_replied = 0
        # (name, version) -> (entry, robot folder, model reply without `instance`); an entry is
        # replaced when its version is reloaded, so the cache is checked by identity.
        self._detail_cache: dict[tuple[str, int], tuple] = {}
        self._detail_lock = threading.Lock()

    # --- lifecycle -------------------------------------------------------------------------------------
    def start(self) -> "PlanningService":
        torch.set_num_threads(self.config.torch_threads)
        sys.setswitchinterval(self.config.gil_switch_interval_s)
        self.registry.scan()
        if self.config.scene_files:
            # every plan is checked against the service scene: fit the arms' sphere models now, not on
            # the first plan (0.3-0.8 s per robot)
            from atp.robot.spheres import arm_spheres
            for e in self.registry.entries():
                try:
                    arm_spheres(e.loaded.robot)
                except AtpError as err:
                    log.warning("model %s/v%d: %s", e.name, e.version, err.message)
        if not self.registry.entries():
            log.warning("no model could be loaded from %s; serving errors until one appears", self.config.store)
        self.batcher = Batcher(max_batch=self.config.max_batch, window_s=self.config.batch_window_s)
        self.obstacle_batcher = Batcher(max_batch=self.config.max_batch, window_s=self.config.batch_window_s,
                                        name="atp-batcher-obstacles")
        self.session = zenoh.open(self.zenoh_settings.to_config())
        p, iid = self.config.prefix, self.instance_id
        handlers = {"plan": self._on_plan, "encode": self._on_encode, "models": self._on_models,
                    "health": self._on_health, "model": self._on_model, "model/file": self._on_model_file,
                    "scenes": self._on_scenes}
        for name in ENDPOINTS:
            for k in (key(p, name), instance_key(p, iid, name)):
                self._queryables.append(self.session.declare_queryable(k, self._guard(handlers[name], k), complete=True))
        self.registry.watch(self.config.reload_interval_s)
        self._scene_subscriber = self.session.declare_subscriber(scene_key(p, "*"), self._on_scene)
        self._token = self.session.liveliness().declare_token(alive_key(p, iid))
        log.info("atp-service %s up: prefix %r, models %s", iid, p,
                 [f"{e.name}/v{e.version}" for e in self.registry.entries()])
        return self

    def stop(self) -> None:
        """Withdraw the liveliness token and the queryables, answer what is queued, close the session."""
        with self._stop_lock:
            if self._stopping:
                return
            self._stopping = True
        log.info("atp-service %s stopping", self.instance_id)
        if self._token is not None:
            self._token.undeclare()
        for q in self._queryables:
            q.undeclare()
        self._queryables.clear()
        if self._scene_subscriber is not None:
            self._scene_subscriber.undeclare()
        # both lanes drain within one drain_timeout_s: the second gets what the first left of it (it kept
        # planning meanwhile)
        deadline = time.monotonic() + self.config.drain_timeout_s
        for b in (self.batcher, self.obstacle_batcher):
            if b is not None:
                b.close(max(0.0, deadline - time.monotonic()))
        self.registry.stop()
        if self.session is not None:
            self.session.close()
        log.info("atp-service %s stopped: %d plans served, %d errors replied", self.instance_id,
                 self.plans_served, self.errors_replied)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # --- replies ---------------------------------------------------------------------------------------
    def _reply(self, query: zenoh.Query, reply_key: str, data: bytes, encoding: str) -> None:
        try:
            query.reply(reply_key, data, encoding=encoding)
        except zenoh.ZError as e:   # the querier is gone or the session is closing: nothing to answer
            log.debug("reply failed: %s", e)

    def _reply_error(self, query: zenoh.Query, error: AtpError | WireFormatError, index: int | None = None) -> None:
        code = error.code if isinstance(error, AtpError) else "invalid_argument"
        body = {"code": code, "message": error.message, "field": error.field}
        if index is not None:
            body["index"] = index
        if isinstance(error, ServiceStopping):
            body["retryable"] = True
        self.errors_replied += 1
        data, enc = encode_payload(body, "json")
        try:
            query.reply_err(data, encoding=enc)
        except zenoh.ZError as e:
            log.debug("reply_err failed: %s", e)

    def _guard(self, handler, reply_key: str):
        """Every query is answered: a domain error as its code, anything unexpected as `internal`."""
        def on_query(query: zenoh.Query):
            try:
                owned = handler(query, reply_key)
            except (AtpError, WireFormatError) as e:
                self._reply_error(query, e)
                owned = False
            except ValidationError as e:
                self._reply_error(query, codec.validation_error(e))
                owned = False
            except Exception as e:  # noqa: BLE001 - logged, answered as `internal`, the service goes on
                log.exception("handler for %s failed", reply_key)
                self._reply_error(query, AtpError(f"internal error: {type(e).__name__}: {e}"))
                owned = False
            if not owned:
                query.drop()
        return on_query

    def _read(self, query: zenoh.Query, parse_params) -> tuple[dict, str]:
        """The request object and the reply format ('json' or 'msgpack')."""
        payload = query.payload
        params = dict(query.parameters)
        fmt_param = params.get("format")
        if payload is not None and len(payload) > 0:
            enc = str(query.encoding) if query.encoding is not None else None
            obj, fmt = codec.decode_payload(payload.to_bytes(), enc)
        else:
            obj, fmt = parse_params(params), "json"
        if fmt_param in ("json", "msgpack"):
            fmt = fmt_param
        if obj.get("format") in ("json", "msgpack"):
            fmt = obj["format"]
        return obj, fmt

    def _on_scene(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            self.scenes.put(name, sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 - a subscriber callback must not raise into zenoh; logged
            log.exception("scene put on %s failed", sample.key_expr)

    # --- handlers (return True when the query was handed to the batcher) ------------------------------
    def _on_plan(self, query: zenoh.Query, reply_key: str) -> bool:
        if self._stopping:
            raise ServiceStopping("the service is shutting down")
        obj, fmt = self._read(query, codec.parse_plan_parameters)
        q = PlanQuery.model_validate(obj)
        entry = self.registry.resolve(q.model, q.version)
        scenes = self.scenes.for_plan(entry.name, q.scene)
        reqs = expand(q, entry, scenes)
        lane = self.obstacle_batcher if any(r.constraints.obstacles for r in reqs) else self.batcher
        lane.submit(Job(entry=entry, requests=reqs, sink=_QuerySink(self, query, reply_key, fmt, entry, reqs, scenes)))
        return True

    def _on_encode(self, query: zenoh.Query, reply_key: str) -> bool:
        obj, fmt = self._read(query, codec.parse_encode_parameters)
        if "positions" not in obj:
            raise InvalidArgumentError("positions (T, D) rad is required, in a JSON or msgpack payload",
                                       field="positions")
        q = EncodeQuery.model_validate(obj)
        entry = self.registry.resolve(q.model, q.version)
        out = entry.planner.encode(q.positions) if _rectangular(q.positions) else None
        if out is None:
            raise InvalidArgumentError("positions must be a (T, D) array: every row the same length", field="positions")
        data, enc = encode_payload(encode_reply(out, entry, self.instance_id), fmt)
        self._reply(query, reply_key, data, enc)
        return False

    def _on_models(self, query: zenoh.Query, reply_key: str) -> bool:
        models = []
        default = self.registry.default_name()
        for e in self.registry.entries():
            cfg = e.planner.model.config
            models.append(ModelInfo(name=e.name, version=e.version, versions=self.registry.versions(e.name),
                                    default=e.name == default, latent_discrete=cfg.latent_discrete,
                                    latent_continuous=cfg.latent_continuous, num_waypoints=cfg.num_waypoints,
                                    joint_names=list(e.loaded.robot.joint_names), robot=e.loaded.robot.name,
                                    ee_link=e.loaded.robot.ee_link, home=e.planner.home.tolist(),
                                    goal_region=e.planner.region.to_dict(), manifest=e.loaded.manifest))
        refused = [RefusedModel(path=p, reason=r) for p, r in self.registry.refused()]
        body = ModelsReply(instance=self.instance_id, models=models, refused=refused).model_dump()
        data, enc = encode_payload(body, self._reply_format(query))
        self._reply(query, reply_key, data, enc)
        return False

    def _on_health(self, query: zenoh.Query, reply_key: str) -> bool:
        entries = self.registry.entries()
        status = "stopping" if self._stopping else ("ok" if entries else "no_models")
        body = HealthReply(status=status, instance=self.instance_id, uptime_s=time.monotonic() - self._started_s,
                           models=[f"{e.name}/v{e.version}" for e in entries],
                           queued_plans=sum(b.queued_plans for b in (self.batcher, self.obstacle_batcher) if b),
                           plans_served=self.plans_served, errors_replied=self.errors_replied).model_dump()
        data, enc = encode_payload(body, self._reply_format(query))
        self._reply(query, reply_key, data, enc)
        return False

    def _detail(self, name: str | None, version: int | None):
        """(robot folder, model reply body) of a loaded version, built once per loaded entry."""
        entry = self.registry.resolve(name, version)
        k = (entry.name, entry.version)
        with self._detail_lock:
            cached = self._detail_cache.get(k)
        if cached is not None and cached[0] is entry:
            return cached[1], cached[2]
        folder = assets.robot_folder(entry.loaded)
        demos, note = assets.demonstrations_doc(entry.loaded, self.config.store)
        body = {"model": {"name": entry.name, "version": entry.version}, "manifest": entry.loaded.manifest,
                "home": entry.planner.home.tolist(), "goal_region": entry.planner.region.to_dict(),
                "robot": assets.robot_files_doc(entry.loaded, folder), "demonstrations": demos,
                "demonstrations_note": note}
        with self._detail_lock:
            self._detail_cache[k] = (entry, folder, body)
        return folder, body

    def _on_model(self, query: zenoh.Query, reply_key: str) -> bool:
        obj, fmt = self._read(query, lambda p: codec.parse_parameters(p, _MODEL_PARAMS))
        q = ModelDetailQuery.model_validate(obj)
        _, body = self._detail(q.model, q.version)
        reply = ModelDetailReply.model_validate({**body, "instance": self.instance_id}).model_dump()
        data, enc = encode_payload(reply, fmt)
        self._reply(query, reply_key, data, enc)
        return False

    def _on_model_file(self, query: zenoh.Query, reply_key: str) -> bool:
        obj, _ = self._read(query, lambda p: codec.parse_parameters(p, _MODEL_PARAMS))
        q = ModelFileQuery.model_validate(obj)
        folder, _ = self._detail(q.model, q.version)
        self._reply(query, reply_key, assets.robot_file_bytes(folder, q.path), OCTET_STREAM)
        return False

    def _on_scenes(self, query: zenoh.Query, reply_key: str) -> bool:
        obj, fmt = self._read(query, lambda p: codec.parse_parameters(p, _SCENES_PARAMS))
        q = ScenesQuery.model_validate(obj)
        scenes = [SceneInfo(name=sc.name, version=sc.version, source=sc.source, model=model,
                            obstacles=[o.to_dict() for o in sc.obstacles], error=sc.error)
                  for model, sc in self.scenes.held(q.name)]
        body = ScenesReply(instance=self.instance_id, scenes=scenes).model_dump()
        data, enc = encode_payload(body, fmt)
        self._reply(query, reply_key, data, enc)
        return False

    @staticmethod
    def _reply_format(query: zenoh.Query) -> str:
        fmt = dict(query.parameters).get("format")
        enc = str(query.encoding) if query.encoding is not None else ""
        return "msgpack" if fmt == "msgpack" or (fmt is None and "msgpack" in enc) else "json"


def _rectangular(rows: list[list[float]]) -> bool:
    return len({len(r) for r in rows}) == 1
