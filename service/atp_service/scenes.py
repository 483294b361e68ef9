"""Scenes: named obstacle lists a perception node puts on `<prefix>/scene/<name>` (the latest put wins),
and the service-wide scene of `atp-service up --scene FILE.json`. No zenoh here: the server hands the
samples' bytes to `SceneStore.put`.

A put that is not a valid scene (not JSON, a bad obstacle, too many) still counts as the scene's newest
version: plans naming the scene are refused with its reason until a valid one arrives, rather than
planned against obstacles the publisher has replaced.
"""

from __future__ import annotations

import json
import logging
import threading
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from atp.errors import InvalidArgumentError
from atp.plan.obstacles import Obstacle, obstacle_from_dict
from atp_client import codec
from atp_client.wire import ObstacleSpec, SceneMessage

log = logging.getLogger("atp_service.scenes")


@dataclass(frozen=True)
class Scene:
    """name, version (1, 2, ... per put received), source ("published" | "service"), obstacles (core, each
    with its wire field, e.g. `scene.obstacles.2`), error: why the newest put was refused (None if valid)."""

    name: str
    version: int
    source: str
    obstacles: tuple[Obstacle, ...] = ()
    error: str | None = None

    def ref(self) -> dict:
        return {"name": self.name, "version": self.version, "source": self.source, "obstacles": len(self.obstacles)}


def obstacle_from_spec(spec: ObstacleSpec, field: str) -> Obstacle:
    """A wire obstacle -> the core's, carrying its field path for error messages."""
    return obstacle_from_dict(spec.model_dump(exclude_none=True), field)


def parse_scene(data: bytes, field_prefix: str) -> tuple[Obstacle, ...]:
    """Scene bytes (JSON: {"obstacles": [...]} or a bare list) -> obstacles. Raises InvalidArgumentError."""
    try:
        doc = json.loads(data)
    except (ValueError, UnicodeDecodeError) as e:
        raise InvalidArgumentError(f"a scene must be JSON: {e}", field=field_prefix) from None
    if isinstance(doc, list):
        doc = {"obstacles": doc}
    try:
        msg = SceneMessage.model_validate(doc)
    except ValidationError as e:
        err = codec.validation_error(e)
        field = f"{field_prefix}.{err.field}" if err.field else field_prefix
        raise InvalidArgumentError(f"{field_prefix}: {err.message}", field=field) from None
    return tuple(obstacle_from_spec(o, f"{field_prefix}.obstacles.{i}") for i, o in enumerate(msg.obstacles))


def load_scene_file(path: Path) -> Scene:
    """The service-wide scene from a JSON file (name: the file's stem). Raises InvalidArgumentError."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise InvalidArgumentError(f"scene file {path}: {e.strerror or e}", field="scene") from None
    try:
        obstacles = parse_scene(data, "service_scene")
    except InvalidArgumentError as e:
        raise InvalidArgumentError(f"scene file {path}: {e.message}", field=e.field) from None
    return Scene(name=Path(path).stem, version=1, source="service", obstacles=obstacles)


class SceneStore:
    """The newest version of every published scene, and the service-wide scenes: `service` maps a model
    name (None: every model) to its Scene."""

    def __init__(self, service: dict[str | None, Scene] | None = None):
        self._service = dict(service or {})
        self._published: dict[str, Scene] = {}
        self._lock = threading.Lock()

    def put(self, name: str, data: bytes) -> Scene:
        """A put on <prefix>/scene/<name> -> the new version (valid or refused)."""
        with self._lock:
            version = self._published[name].version + 1 if name in self._published else 1
        try:
            scene = Scene(name, version, "published", parse_scene(data, "scene"))
            log.info("scene %r version %d: %d obstacles", name, version, len(scene.obstacles))
        except InvalidArgumentError as e:
            scene = Scene(name, version, "published", error=e.message)
            log.warning("scene %r version %d refused: %s", name, version, e.message)
        with self._lock:
            self._published[name] = scene
        return scene

    def held(self, name: str | None = None) -> list[tuple[str | None, Scene]]:
        """(model or None, scene) of every scene held, service scenes first, published ones by name; only
        those called `name` when given."""
        with self._lock:
            published = sorted(self._published.items())
        out = [(model, s) for model, s in self._service.items()] + [(None, s) for _, s in published]
        return [(m, s) for m, s in out if name is None or s.name == name]

    def service_scenes(self, model: str) -> list[Scene]:
        return [s for key, s in self._service.items() if key is None or key == model]

    def published(self, name: str) -> Scene:
        """The newest version of a published scene; InvalidArgumentError (field `scene`) if none was
        received or the newest was refused."""
        with self._lock:
            scene = self._published.get(name)
        if scene is None:
            raise InvalidArgumentError(f"no scene named '{name}' has been published on scene/{name}", field="scene")
        if scene.error is not None:
            raise InvalidArgumentError(f"scene '{name}' version {scene.version} was refused: {scene.error}",
                                       field="scene")
        return scene

    def for_plan(self, model: str, name: str | None) -> list[Scene]:
        """The scenes a plan of `model` naming scene `name` (or None) is checked against."""
        scenes = self.service_scenes(model)
        if name is not None:
            scenes.append(self.published(name))
        return scenes
