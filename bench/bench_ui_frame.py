"""What one frame of the tuning page costs to render in headless Chromium without a GPU (software WebGL),
and what each part of the scene adds: the renderer's share of bench_ui's latency, isolated.

The page (atp_ui.page.TuningPage) runs in this process against `atp-service up` (bundled store); Chromium
is started with --disable-gpu-vsync --disable-frame-rate-limit, so animation frames follow each other as
fast as they render (with vsync a frame's time rounds up to 16.7 ms steps). A scene node the page adds
every 40 ms keeps viser's client rendering. Frame time: the median requestAnimationFrame interval of 26
frames. Variants alternate, `--reps` times each (the machine's load moves timings): the page as drawn; the
same with one part hidden (grid, arm, goal handle, hand path band, demonstration ghosts, region box); an
empty scene (every part hidden: the clear, multisampling and read-back of the canvas alone); the ghosts
drawn as 1.5-pixel lines, as the page drew them before, instead of bands.

    python -m bench.bench_ui_frame [--reps 6] [--window 1400x900] [--out bench/results/experiments/ui_frame.json]
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
UNCAPPED = ("--disable-gpu-vsync", "--disable-frame-rate-limit")
TICK_S = 0.04
SETTLE_S = 0.3
FRAMES_JS = """
const done = arguments[arguments.length - 1]; const t = [];
function step(now) { t.push(now); if (t.length < 30) requestAnimationFrame(step); else done(t); }
requestAnimationFrame(step);
"""


def _frame_ms(driver) -> float:
    time.sleep(SETTLE_S)
    return float(np.median(np.diff(driver.execute_async_script(FRAMES_JS))[3:]))


def run(reps: int, window=(1400, 900)) -> dict:
    import viser

    import atp_ui.browser as browser
    from atp_client import Client
    from atp_client.zconfig import ZenohSettings
    from atp_sim.launch import endpoint, free_port, service_process
    from atp_ui.config import UiConfig
    from atp_ui.kinematics import segments
    from atp_ui.page import TuningPage

    svc, http = free_port(), free_port()
    flags = browser.CHROMIUM_FLAGS
    browser.CHROMIUM_FLAGS = flags + UNCAPPED
    try:
        with service_process(svc, ROOT / "model_store"):
            settings = ZenohSettings(mode="peer", connect=(endpoint(svc),), multicast_scouting=False)
            with Client(settings=settings) as client:
                client.wait_for_service(10)
                server = viser.ViserServer(host="127.0.0.1", port=http, verbose=False)
                page = TuningPage(server, client, UiConfig(port=http))
                tick = server.scene.add_frame("/bench/tick", show_axes=False)
                stop = threading.Event()

                def ticker():
                    i = 0
                    while not stop.wait(TICK_S):
                        i += 1
                        tick.position = (0.0, 0.0, 1e-4 * (i % 2))

                threading.Thread(target=ticker, daemon=True).start()
                try:
                    with browser.chromium(window=window) as driver:
                        pd = browser.PageDriver(driver, f"http://127.0.0.1:{http}/")
                        pd.open()
                        pd.dismiss_notifications()
                        time.sleep(2.0)
                        parts = {"grid": [page._grid], "arm": list(page._arm.meshes), "goal handle": [page.goal_handle],
                                 "hand path band": [page._path.mesh], "demonstration ghosts": list(page._ghosts),
                                 "region box": [page._region]}
                        # the ghosts as the page drew them before: lines 1.5 px wide (one node each)
                        line_ghosts = [server.scene.add_line_segments(
                            f"/bench/ghost_lines/{i}", segments(d["ee_positions_m"]), (230, 200, 170), thickness=1.5,
                            thickness_units="screen", visible=False) for i, d in enumerate(page.view.demos)]
                        every = [h for hs in parts.values() for h in hs]
                        variants = {"page": [], **{f"without {k}": [] for k in parts}, "empty scene": [],
                                    "ghosts as lines": []}

                        def show(hidden):
                            off = {id(h) for h in hidden}
                            for h in every:
                                h.visible = id(h) not in off
                            for h in line_ghosts:
                                h.visible = name == "ghosts as lines"

                        for _ in range(reps):
                            for name in variants:
                                hidden = [] if name == "page" else every if name == "empty scene" else \
                                    parts["demonstration ghosts"] if name == "ghosts as lines" else \
                                    parts[name.removeprefix("without ")]
                                show(hidden)
                                variants[name].append(_frame_ms(driver))
                        show([])
                        canvas = driver.execute_script(
                            "const c = document.querySelector('canvas'); return [c.clientWidth, c.clientHeight];")
                finally:
                    stop.set()
                    page.close()
                    server.stop()
    finally:
        browser.CHROMIUM_FLAGS = flags
    med = {k: float(np.median(v)) for k, v in variants.items()}
    return {
        "benchmark": "ui frame: render time of one frame of the tuning page, software WebGL, uncapped frame rate",
        "browser": f"Debian chromium, headless, SwiftShader, window {window[0]}x{window[1]}, canvas {canvas[0]}x{canvas[1]}",
        "frame_ms_median": med,
        "part_costs_ms": {k.removeprefix("without "): med["page"] - v for k, v in med.items() if k.startswith("without ")},
        "runs_ms": variants,
        "reps": reps,
        "load_average_1min": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    from bench.common import emit

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--window", default="1400x900")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.window.lower().split("x"))
    emit(run(args.reps, (w, h)), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
