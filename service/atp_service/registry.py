"""The loaded models of a model store, kept current while the service runs.

A scan loads every version folder not yet seen (the newest `keep_versions` that load, per name), drops versions
whose folder vanished, and refuses a corrupt or half-written folder with a logged reason; a refused folder
is tried again once its files change (a copy that was still being written). Swapping in a new version
replaces a dict under a lock: a query already holding the old planner finishes with it.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path

from atp.errors import ModelStoreError, UnknownModelError
from atp.plan.planner import Planner
from atp.store import MANIFEST, WEIGHTS, LoadedModel, list_names, list_versions, load_version

log = logging.getLogger("atp_service.registry")

DEFAULT_MODEL_NAME = "lwr4-grasp"
DEFAULT_KEEP_VERSIONS = 3


@dataclass(frozen=True)
class Entry:
    """One loaded model version and its planner."""

    loaded: LoadedModel
    planner: Planner

    @property
    def name(self) -> str:
        return self.loaded.name

    @property
    def version(self) -> int:
        return self.loaded.version


def _signature(folder: Path) -> tuple:
    """What changes when a folder is (re)written: mtimes and sizes of the manifest, weights and folder."""
    sig = []
    for p in (folder, folder / MANIFEST, folder / WEIGHTS):
        try:
            st = p.stat()
            sig.append((st.st_mtime_ns, st.st_size))
        except FileNotFoundError:
            sig.append(None)
    return tuple(sig)


class ModelRegistry:
    def __init__(self, store: Path, default_model: str | None = None, keep_versions: int = DEFAULT_KEEP_VERSIONS):
        if keep_versions < 1:
            raise ValueError("keep_versions must be >= 1")
        self.store = Path(store)
        self.keep_versions = keep_versions
        self._default_name = default_model
        self._lock = threading.Lock()
        self._models: dict[str, dict[int, Entry]] = {}
        self._refused: dict[Path, tuple[tuple, str]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- scanning --------------------------------------------------------------------------------------
    def scan(self) -> list[str]:
        """Bring the loaded set in line with the store. Returns what changed ('loaded x/v2', ...)."""
        changes = []
        names = list_names(self.store)
        with self._lock:
            current = {n: dict(v) for n, v in self._models.items()}
            refused_now = dict(self._refused)
        for name in names:
            have = current.setdefault(name, {})
            kept: list[int] = []
            for v in reversed(list_versions(self.store, name)):   # newest first, until keep_versions load
                if len(kept) == self.keep_versions:
                    break
                if v in have:
                    kept.append(v)
                    continue
                folder = self.store / name / f"v{v}"
                sig = _signature(folder)
                refused = refused_now.get(folder)
                if refused is not None and refused[0] == sig:
                    continue
                try:
                    loaded = load_version(folder)
                    if loaded.name != name or loaded.version != v:
                        raise ModelStoreError(f"{folder}: manifest says {loaded.name}/v{loaded.version}")
                except ModelStoreError as e:
                    refused_now[folder] = (sig, e.message)
                    log.warning("refused model %s: %s", folder, e.message)
                    continue
                refused_now.pop(folder, None)
                have[v] = Entry(loaded=loaded, planner=Planner(loaded))
                kept.append(v)
                changes.append(f"loaded {name}/v{v}")
            for v in list(have):
                if v not in kept:
                    del have[v]
                    changes.append(f"unloaded {name}/v{v}")
        for name in list(current):
            if name not in names or not current[name]:
                if current[name]:
                    changes.append(f"unloaded {name}")
                del current[name]
        for folder in list(refused_now):
            if not folder.exists():
                del refused_now[folder]
        with self._lock:
            self._models = current
            self._refused = refused_now
        for c in changes:
            log.info("%s", c)
        return changes

    def watch(self, interval_s: float) -> None:
        """Rescan every interval_s seconds in a daemon thread until stop()."""
        def loop():
            while not self._stop.wait(interval_s):
                try:
                    self.scan()
                except OSError as e:
                    log.warning("model store scan failed: %s", e)
                except Exception:  # noqa: BLE001 - the watcher must outlive a bad scan; logged with traceback
                    log.exception("model store scan failed")
        self._thread = threading.Thread(target=loop, name="atp-model-watch", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    # --- lookups ---------------------------------------------------------------------------------------
    def default_name(self) -> str | None:
        with self._lock:
            names = sorted(self._models)
        if self._default_name is not None:
            return self._default_name
        if DEFAULT_MODEL_NAME in names:
            return DEFAULT_MODEL_NAME
        return names[0] if names else None

    def resolve(self, name: str | None, version: int | None = None) -> Entry:
        """The entry for name (default model if None) and version (newest if None)."""
        name = name or self.default_name()
        with self._lock:
            versions = self._models.get(name) if name else None
            if not versions:
                loaded = sorted(self._models)
                raise UnknownModelError(f"no model {name!r} is loaded (loaded: {loaded})", field="model")
            if version is None:
                return versions[max(versions)]
            if version not in versions:
                raise UnknownModelError(f"model {name!r} has no loaded version {version} (loaded: {sorted(versions)})",
                                        field="version")
            return versions[version]

    def entries(self) -> list[Entry]:
        """The newest version of every name."""
        with self._lock:
            return [vs[max(vs)] for _, vs in sorted(self._models.items())]

    def versions(self, name: str) -> list[int]:
        with self._lock:
            return sorted(self._models.get(name, {}))

    def refused(self) -> list[tuple[str, str]]:
        with self._lock:
            items = sorted(self._refused.items())
        return [(str(p), reason) for p, (_, reason) in items]
