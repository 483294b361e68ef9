"""The tuning page: from a slider change to the new plan drawn in the browser, against the plan's round
trip through zenoh, measured in one run.

Processes on loopback, explicit endpoints: `atp-service up` (bundled store), `atp-ui up` connected to it,
Debian's headless Chromium (selenium) on the page. Each change is one mouse click on the z1 slider's track
(a drag sends the same update message per step).

Timestamps are the page's own clock (performance.now()), taken by a script the bench installs
(atp_ui.browser.TIMING_PROBE_JS):
  input  the pointerdown event, capture phase, before the slider sees it;
  shown  a MutationObserver sees #atp-status get the new plan's number. The page server sends that
         status after the plan's scene updates (hand path, arm) in one flush on the same websocket; viser's
         client applies queued messages at the start of an animation frame (frame A: poses are written to
         three.js objects there) and the props they change (line points, the status) through a React commit
         right after frame A's WebGL calls were issued, so the status shows within frame A's task;
  next   the next requestAnimationFrame callback after `shown` (frame B): three.js has issued frame B's
         WebGL calls (viser's loop runs before this callback);
  drawn  when the frame that draws the whole plan has rendered. The bench reads the types of the messages
         that reached the page between the click and `shown` (the same hook below): when they only move
         scene nodes and bones (and update the control panel), viser's client applies them without React in
         frame A, so drawn = the end of the task `shown` happened in (frame A's render and canvas read-back:
         with software WebGL Chromium reads the canvas back for its software compositor inside the frame's
         task); otherwise (line points, new nodes: a React commit) it is the end of frame B's task (a
         MessageChannel message posted from the `next` callback). `drawn_in_frame` counts which.
Before this round `drawn` was `next`, before the render of the frame that drew the path. Since this round
the page's hand path is a skinned mesh whose bones move (atp_ui.ribbon), so a plan is drawn in frame A.
A script hooked in before the page's own (CDP) also stamps the messages the page posts to viser's
websocket worker and receives from it, splitting `shown` into: input -> sent (the widget; Mantine's
slider applies a pointer move in an animation frame), sent -> received (viser's server, the page's
plan query through zenoh, the scene updates, back), received -> shown (waiting for a frame to apply it).
The round trip is the page server's own Client.plan() time for the same plans (shown on the page,
read from its data-round-trip-ms), and, as a cross-check, this process's Client.plan() for the same
requests with the same idle gaps between them (on a loaded machine a query after a pause costs more than
back to back). Frame time: the median rAF interval of the page, measured in the run.
viser's client sends a control's changes at most every 50 ms and keeps rendering for 250 ms after each
scene change; clicks here are 400 ms apart, so each starts from an idle page and is sent at once.

Target: drawn p50 <= 2 x round-trip p50 + one frame.

    python -m bench.bench_ui [--changes 50] [--window 1400x900] [--out bench/results/ui.json]
    python -m bench.bench_ui --against REV [--rounds 3] --changes 15 --out bench/results/experiments/ui_against_base.json
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

from atp_client import Client
from atp_client.zconfig import ZenohSettings
from atp_sim.launch import Process, endpoint, free_port, service_process
from atp_ui.browser import PageDriver, chromium
from atp_ui.cli import READY_TEXT, up_argv
from bench.common import emit

ROOT = Path(__file__).resolve().parents[1]
SLIDER = "z1 ★"
# viser's page renders continuously for 250 ms after each scene change (its "settle window"); changes are
# made from an idle page, as a person pausing between adjustments (a drag streams them, see README).
PRESS_GAP_S = 0.4
FRACTIONS = (0.6, 0.7, 0.55, 0.65)       # where on the z1 track each click lands: z1 ~ +0.6, +1.2, +0.3, +0.9
WARMUP = 5
# Messages viser's client applies without React, in the animation frame that drains them (scene node and
# bone poses: written to three.js objects in the frame loop) or that only touch the control panel (its
# DOM is painted in that frame): a plan whose messages are all of these is drawn in that frame.
FRAME_APPLIED = frozenset({"SetPositionMessage", "SetOrientationMessage", "SetBonePositionMessage",
                           "SetBoneOrientationMessage", "GuiUpdateMessage"})
# Installed before the page's scripts (CDP): viser talks to its websocket from a Worker; timestamps of
# every message the page posts to it (outgoing) and receives from it (incoming), for the breakdown.
WORKER_HOOK_JS = """
(() => {
  const W = window.Worker;
  const ws = window.__atpWs = {sent: [], recv: [], types: []};
  function Hooked(...args) {
    const w = new W(...args);
    const post = w.postMessage.bind(w);
    w.postMessage = (...a) => { ws.sent.push(performance.now()); return post(...a); };
    w.addEventListener('message', (e) => {
      ws.recv.push(performance.now());
      const m = e.data && e.data.messages;
      ws.types.push(m ? Array.from(new Set(m.map((x) => x.type))) : [String(e.data && e.data.type)]);
    });
    return w;
  }
  Hooked.prototype = W.prototype;
  window.Worker = Hooked;
})();
"""
FRAME_SAMPLES_JS = """
const done = arguments[arguments.length - 1];
const t = [];
function step(now) { t.push(now); if (t.length < 61) requestAnimationFrame(step); else done(t); }
requestAnimationFrame(step);
"""


def _bin(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    return str(exe) if exe.exists() else name


def one_change(page: PageDriver, fraction: float, last_seq: int, timeout_s: float = 20.0) -> dict:
    """Click the slider's track at fraction of its width; wait until the next plan is drawn; its
    timings (ms)."""
    n_inputs = len(page.probe()["inputs"])
    page.click_slider(SLIDER, fraction)

    def drawn():
        probe = page.probe()
        recs = [r for r in probe["shown"] if r["seq"] > last_seq and r["tDone"] is not None
                and r["tShownTaskEnd"] is not None]
        return (probe, recs[-1]) if recs and len(probe["inputs"]) > n_inputs else None

    probe, rec = page.wait_for(drawn, timeout_s, "the plan of a slider change")
    if rec["state"] != "ok":
        raise RuntimeError(f"the page showed an error for a slider change: {page.status()}")
    t_in = probe["inputs"][n_inputs]
    ws = page.d.execute_script("return window.__atpWs || null;")
    out = {"seq": rec["seq"], "shown_ms": rec["tShown"] - t_in, "next_frame_ms": rec["tFrame"] - t_in,
           "round_trip_ms": rec["roundTripMs"]}
    types: set[str] = set()
    if ws:
        sent = [t for t in ws["sent"] if t >= t_in]
        got = [(t, ty) for t, ty in zip(ws["recv"], ws["types"]) if sent and sent[0] <= t <= rec["tShown"]]
        for _, ty in got:
            types.update(ty)
        if sent and got:
            out.update(input_to_sent_ms=sent[0] - t_in, sent_to_received_ms=got[0][0] - sent[0],
                       received_to_shown_ms=rec["tShown"] - got[-1][0])
    # Which frame draws the plan: the one that applied its messages (frame A, ends at tShownTaskEnd) when
    # they only move poses and bones; else the next one (frame B, ends at tDone). Unknown: frame B.
    frame_a = bool(types) and types <= FRAME_APPLIED
    out["drawn_in"] = "A" if frame_a else "B"
    out["drawn_ms"] = (rec["tShownTaskEnd"] if frame_a else rec["tDone"]) - t_in
    out["frame_b_done_ms"] = rec["tDone"] - t_in
    out["frame_a_render_ms"] = rec["tShownTaskEnd"] - rec["tShown"]
    out["frame_b_render_ms"] = rec["tDone"] - rec["tFrame"]
    out["message_types"] = sorted(types)
    return out


def page_block(svc_port: int, changes: int, window, ui_source: Path | None = None) -> dict:
    """One `atp-ui up` (this checkout's, or the one under ui_source: its ui/ folder first on the path) and
    one fresh Chromium on it: WARMUP + changes slider clicks. Rows (ms), rAF intervals, console errors."""
    http = free_port()
    argv = up_argv(http, connect=[endpoint(svc_port)], exe=_bin("atp-ui"))
    env = None
    if ui_source is not None:
        argv = [sys.executable, "-m", "atp_ui.cli", *argv[1:]]
        env = {"PYTHONPATH": str(ui_source / "ui")}
    with Process(argv, READY_TEXT, "atp-ui", env=env), chromium(window=window) as driver:
        driver.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": WORKER_HOOK_JS})
        page = PageDriver(driver, f"http://127.0.0.1:{http}/")
        page.open()
        page.install_probe()
        frames = np.diff(driver.execute_async_script(FRAME_SAMPLES_JS))
        seq = int(page.status()["seq"])
        rows = []
        for i in range(WARMUP + changes):
            r = one_change(page, FRACTIONS[i % len(FRACTIONS)], seq)
            seq = r["seq"]
            if i >= WARMUP:
                rows.append(r)
            time.sleep(PRESS_GAP_S)
        return {"rows": rows, "frames": frames, "z_last": page.status()["z"], "errors": page.console_errors()}


def _p50(rows: list[dict], key: str) -> float:
    return float(np.median([r[key] for r in rows]))


def against(base: str, changes: int, rounds: int, window=(1400, 900)) -> dict:
    """This checkout's page against revision `base`'s (its ui/ exported with git archive), one service,
    alternating blocks of changes (which goes first alternates too): the machine's load moves timings
    2-3x, so only a comparison made side by side means something."""
    import subprocess
    import tempfile

    runs: dict[str, list[dict]] = {"base": [], "this": []}
    with tempfile.TemporaryDirectory(prefix="atp-bench-ui-") as tmp:
        src = Path(tmp) / "base"
        src.mkdir()
        archive = subprocess.run(["git", "archive", base, "ui"], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
        svc_port = free_port()
        with service_process(svc_port, ROOT / "model_store"):
            for k in range(rounds):
                for name in (("base", "this") if k % 2 == 0 else ("this", "base")):
                    block = page_block(svc_port, changes, window, src if name == "base" else None)
                    runs[name] += block["rows"]
    keys = ("drawn_ms", "frame_b_done_ms", "next_frame_ms", "shown_ms", "round_trip_ms", "input_to_sent_ms",
            "sent_to_received_ms", "received_to_shown_ms", "frame_a_render_ms", "frame_b_render_ms")
    out = {name: {k: _p50(rows, k) for k in keys if all(k in r for r in rows)} | {"changes": len(rows)}
           for name, rows in runs.items()}
    for name, rows in runs.items():
        out[name]["drawn_in_frame"] = {f: sum(r["drawn_in"] == f for r in rows) for f in ("A", "B")}
    return {"benchmark": "ui: this page against a base revision's, alternating blocks, p50 ms",
            "base_revision": base, "this_revision": subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip(),
            "rounds": rounds, "changes_per_block": changes,
            "browser": f"Debian chromium, headless, software WebGL (SwiftShader), window {window[0]}x{window[1]}",
            "load_average_1min": __import__("os").getloadavg()[0],
            "drawn_ratio_this_over_base": out["this"]["drawn_ms"] / out["base"]["drawn_ms"], **out}


def run(changes: int, window=(1400, 900)) -> dict:
    svc_port = free_port()
    with service_process(svc_port, ROOT / "model_store"):
        block = page_block(svc_port, changes, window)
        rows, frames, z_last, errors = block["rows"], block["frames"], block["z_last"], block["errors"]
        # the same requests from this process, straight through zenoh (the cross-check)
        settings = ZenohSettings(mode="peer", connect=(endpoint(svc_port),), multicast_scouting=False)
        direct = []
        with Client(settings=settings) as client:
            client.wait_for_service(10)
            for i in range(WARMUP + changes):
                z = [0.0, 0.05 * (i % 10), 0.0, 0.0, 0.0]
                t0 = time.perf_counter()
                client.plan([0.0, -0.7, 0.2], c=0, z=z)
                if i >= WARMUP:
                    direct.append((time.perf_counter() - t0) * 1e3)
                time.sleep(PRESS_GAP_S)          # the same idle gaps as the page's changes
    drawn = np.array([r["drawn_ms"] for r in rows])
    nxt = np.array([r["next_frame_ms"] for r in rows])
    shown = np.array([r["shown_ms"] for r in rows])
    rt = np.array([r["round_trip_ms"] for r in rows])
    frame_ms = float(np.median(frames))
    target = 2.0 * float(np.median(rt)) + frame_ms
    p50 = float(np.median(drawn))
    return {
        "benchmark": "ui: slider change to the new plan drawn in the browser vs the plan's zenoh round trip",
        "machine": {"cpus": __import__("os").cpu_count(), "python": platform.python_version()},
        "changes": changes,
        "drawn_ms": {"p50": p50, "p90": float(np.percentile(drawn, 90)), "min": float(drawn.min()),
                     "max": float(drawn.max())},
        "shown_ms": {"p50": float(np.median(shown)), "p90": float(np.percentile(shown, 90))},
        "next_frame_ms": {"p50": float(np.median(nxt)), "p90": float(np.percentile(nxt, 90)),
                          "what": "click -> the callbacks of the frame that draws the new path (its WebGL "
                                  "calls issued, not yet rendered): the previous rounds' `drawn`"},
        "round_trip_ms_page_client": {"p50": float(np.median(rt)), "p90": float(np.percentile(rt, 90))},
        "round_trip_ms_bench_client": {"p50": float(np.median(direct)), "p90": float(np.percentile(direct, 90))},
        "breakdown_p50_ms": {k: float(np.median([r[k] for r in rows if k in r])) for k in
                             ("input_to_sent_ms", "sent_to_received_ms", "received_to_shown_ms")
                             if any(k in r for r in rows)},
        "frame_b_done_ms": {"p50": _p50(rows, "frame_b_done_ms"),
                            "what": "click -> the end of the frame after the one that applied the plan's "
                                    "messages (where line points land)"},
        "drawn_in_frame": {f: sum(r["drawn_in"] == f for r in rows) for f in ("A", "B")},
        "message_types_of_a_plan": sorted({t for r in rows for t in r["message_types"]}),
        "render_ms_p50": {"frame_a": _p50(rows, "frame_a_render_ms"), "frame_b": _p50(rows, "frame_b_render_ms"),
                          "what": "a frame's render and canvas read-back: status shown -> end of its task "
                                  "(frame A), next frame's callbacks -> end of its task (frame B)"},
        "frame_ms": {"median": frame_ms, "min": float(frames.min()), "max": float(frames.max())},
        "target_ms": target,
        "target": "drawn p50 <= 2 x round-trip p50 (the page's client) + one frame (median rAF interval)",
        "met": p50 <= target,
        "drawn_over_round_trip": p50 / float(np.median(rt)),
        "browser": f"Debian chromium, headless, software WebGL (SwiftShader), window {window[0]}x{window[1]}",
        "console_errors": len(errors),
        "load_average_1min": __import__("os").getloadavg()[0],
        "last_z_shown": z_last,
        "how_drawn_is_detected": "page clock: pointerdown (capture) -> the end of the main-thread task of the "
                                 "first animation frame after a MutationObserver sees #atp-status carry the "
                                 "plan's number (that frame draws the new path; Chromium reads the software-"
                                 "rendered WebGL canvas back inside that task); the page server sends the "
                                 "status after the plan's scene updates, in one flush",
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--changes", type=int, default=50)
    ap.add_argument("--window", default="1400x900", help="browser window WIDTHxHEIGHT (default 1400x900)")
    ap.add_argument("--against", metavar="REV", help="compare this page with revision REV's page instead, "
                    "in alternating blocks of --changes changes")
    ap.add_argument("--rounds", type=int, default=3, help="with --against: blocks per page (default 3)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.window.lower().split("x"))
    if args.against:
        emit(against(args.against, args.changes, args.rounds, (w, h)), args.out)
    else:
        emit(run(args.changes, (w, h)), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
