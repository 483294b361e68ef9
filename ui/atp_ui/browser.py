"""Driving the page in a real browser, for the tests and bench/bench_ui.py: Debian's headless Chromium
through chromedriver (selenium), a fresh profile per run, nothing fetched from outside.

viser's controls are Mantine (React) widgets: each input has the id its `<label for=...>` names, a
slider's thumb is its `[role=slider]` element (arrow keys move it one step, as a person would), a
number field is an `<input>`. The page's status line is `#atp-status`, whose data attributes the page
sets after it has drawn a plan (atp_ui.page).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
CHROMIUM_FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-default-apps", "--enable-unsafe-swiftshader")
WINDOW = (1400, 900)
POLL_S = 0.005

# Records, in the page's own clock (performance.now(), ms): every keydown and pointerdown (capture phase, before the
# widget sees it) and, for every change of #atp-status's data-seq: the moment the page showed it (a
# MutationObserver: tShown); the end of the task it was shown in (tShownTaskEnd, a MessageChannel message
# posted then: the status shows in the animation frame that applied the plan's messages, and Chromium reads a
# software-rendered WebGL canvas back inside that frame's task, so this is when that frame's pixels exist);
# the next animation frame's callbacks (tFrame: viser's render loop ran before, the frame's WebGL calls are
# issued) and the end of that frame's task (tDone). viser's client writes node and bone poses to three.js in
# the frame that applies the messages (frame A) but changed props (line points) through a React commit after
# it, drawn in the next frame (B). bench/bench_ui.py picks the frame from the messages a plan sent.
TIMING_PROBE_JS = """
if (!window.__atpProbe) {
  const probe = window.__atpProbe = {inputs: [], shown: []};
  document.addEventListener('keydown', () => probe.inputs.push(performance.now()), true);
  document.addEventListener('pointerdown', () => probe.inputs.push(performance.now()), true);
  let last = null;
  const check = () => {
    const el = document.getElementById('atp-status');
    if (!el || el.dataset.seq === last) return;
    last = el.dataset.seq;
    const rec = {seq: Number(el.dataset.seq), state: el.dataset.state,
                 roundTripMs: Number(el.dataset.roundTripMs || 'NaN'), tShown: performance.now(), tShownTaskEnd: null, tFrame: null, tDone: null};
    probe.shown.push(rec);
    const end = new MessageChannel();
    end.port1.onmessage = () => { rec.tShownTaskEnd = performance.now(); };
    end.port2.postMessage(0);
    requestAnimationFrame(() => {
      rec.tFrame = performance.now();
      const ch = new MessageChannel();
      ch.port1.onmessage = () => { rec.tDone = performance.now(); };
      ch.port2.postMessage(0);
    });
  };
  new MutationObserver(check).observe(document.body, {subtree: true, childList: true, attributes: true,
                                                      characterData: true});
  check();
}
"""


class BrowserMissing(RuntimeError):
    pass


def require_chromium() -> None:
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not Path(p).exists()]
    if missing:
        raise BrowserMissing(f"{missing} not installed: `apt-get install -y chromium chromium-driver` "
                             "(make test does it when missing)")


@contextmanager
def chromium(window=WINDOW):
    """A headless Chromium driven by selenium; quits and removes its profile on exit."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    require_chromium()
    profile = tempfile.mkdtemp(prefix="atp-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in CHROMIUM_FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--window-size={window[0]},{window[1]}")
    opts.add_argument(f"--user-data-dir={profile}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


class PageDriver:
    """The tuning page in a selenium driver."""

    def __init__(self, driver, url: str):
        self.d, self.url = driver, url
        self.log: list[dict] = []

    def open(self, timeout_s: float = 60.0) -> dict:
        """Load the page and wait for its first plan; returns the status."""
        self.d.get(self.url)
        return self.wait_status(lambda s: s.get("state") == "ok", timeout_s, "the first plan")

    # --- reading -----------------------------------------------------------------------------------
    def dataset(self, element_id: str) -> dict:
        return self.d.execute_script(
            "const e = document.getElementById(arguments[0]);"
            "return e ? Object.assign({text: e.innerText}, e.dataset) : {};", element_id)

    def status(self) -> dict:
        return self.dataset("atp-status")

    def wait_for(self, fn, timeout_s: float, what: str):
        end = time.monotonic() + timeout_s
        while True:
            value = fn()
            if value:
                return value
            if time.monotonic() > end:
                raise TimeoutError(f"waited {timeout_s} s for {what}")
            time.sleep(POLL_S)

    def wait_status(self, pred, timeout_s: float = 20.0, what: str = "a status") -> dict:
        def probe():
            s = self.status()
            return s if s and pred(s) else None
        return self.wait_for(probe, timeout_s, what)

    def console(self) -> list[dict]:
        """Browser log entries since the last call (kept in self.log too)."""
        entries = self.d.get_log("browser")
        self.log += entries
        return entries

    def console_errors(self) -> list[dict]:
        self.console()
        return [e for e in self.log if e.get("level") == "SEVERE"]

    def foreign_requests(self) -> list[str]:
        """Resources the page loaded from anywhere but its own origin (data: and blob: URLs are local)."""
        return self.d.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name)"
            ".filter(n => !n.startsWith(location.origin) && !n.startsWith('data:') && !n.startsWith('blob:')"
            " && !n.startsWith(location.origin.replace('http', 'ws')));")

    # --- controls ----------------------------------------------------------------------------------
    def control(self, label: str):
        """The input element a label names (viser: `<label for=uuid>` and the widget's id)."""
        from selenium.webdriver.common.by import By

        lab = self.wait_for(lambda: self.d.find_elements(By.XPATH, f"//label[normalize-space(.)='{label}']"),
                            20.0, f"the control labelled {label!r}")[0]
        return self.d.find_element(By.ID, lab.get_attribute("for"))

    def slider_thumb(self, label: str):
        from selenium.webdriver.common.by import By

        return self.control(label).find_element(By.CSS_SELECTOR, "[role=slider]")

    def press(self, label: str, key: str, times: int = 1) -> None:
        """Focus a slider's thumb and press key (selenium Keys.ARROW_RIGHT ...) `times` times."""
        thumb = self.slider_thumb(label)
        for _ in range(times):
            thumb.send_keys(key)

    def click_slider(self, label: str, fraction: float) -> None:
        """Click a slider's track at `fraction` (0 = left end, 1 = right end) of its width, as a mouse
        does. (Arrow keys on a focused thumb also turn viser's camera: its key handler ignores only form
        fields.)"""
        from selenium.webdriver.common.action_chains import ActionChains

        from selenium.webdriver.common.by import By

        track = self.control(label).find_element(By.CSS_SELECTOR, ".mantine-Slider-trackContainer")
        self.d.execute_script("arguments[0].scrollIntoView({block: 'center'});", track)
        width = track.rect["width"]
        ActionChains(self.d).move_to_element_with_offset(track, int((fraction - 0.5) * width), 0).click().perform()

    def choose(self, label: str, option: str) -> None:
        """Open a dropdown and click one of its options (Mantine renders them with role=option)."""
        from selenium.webdriver.common.by import By

        self.control(label).click()
        opt = self.wait_for(lambda: [o for o in self.d.find_elements(By.CSS_SELECTOR, "[role=option]")
                                     if o.text.strip() == option and o.is_displayed()], 10.0, f"option {option!r}")
        opt[0].click()

    def scroll_panel_to_top(self) -> None:
        self.d.execute_script("document.querySelectorAll('*').forEach(e => { if (e.scrollTop > 0) e.scrollTop = 0; });")

    def type_number(self, label: str, value: float | str) -> None:
        """Replace a number field's text, as typed."""
        from selenium.webdriver.common.keys import Keys

        box = self.control(label)
        box.click()
        box.send_keys(Keys.CONTROL, "a")
        box.send_keys(str(value))

    def type_text(self, label: str, text: str) -> None:
        """Replace a text field's content, as typed (empty text clears it)."""
        from selenium.webdriver.common.keys import Keys

        from selenium.webdriver.common.by import By

        # viser's text input carries no id for its label: the input that follows the label
        box = self.wait_for(lambda: self.d.find_elements(
            By.XPATH, f"//label[normalize-space(.)='{label}']/following::input[1]"), 20.0, f"the field {label!r}")[0]
        box.click()
        box.send_keys(Keys.CONTROL, "a")
        box.send_keys(text if text else Keys.BACKSPACE)

    def button(self, text: str):
        from selenium.webdriver.common.by import By

        return self.wait_for(lambda: self.d.find_elements(By.XPATH, f"//button[normalize-space(.)='{text}']"),
                             20.0, f"the button {text!r}")[0]

    def dismiss_notifications(self) -> None:
        """Close viser's toasts (the software-WebGL notice of a GPU-less machine) before screenshots."""
        self.d.execute_script(
            "document.querySelectorAll('.mantine-Notification-closeButton, .mantine-Notifications-root button')"
            ".forEach(b => b.click());")

    def screenshot(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.d.save_screenshot(str(path))
        return path

    # --- timing ------------------------------------------------------------------------------------
    def install_probe(self) -> None:
        self.d.execute_script(TIMING_PROBE_JS)

    def probe(self) -> dict:
        return self.d.execute_script("return window.__atpProbe;")
