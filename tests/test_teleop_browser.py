"""`lcdp teleop push-return` end to end in a real headless browser (Debian's Chromium, driven by Playwright).

Each test starts the command as a subprocess, reads the `Meshcat: URL` line it prints, opens the URL
and types into the page as an operator would; then it checks the dataset and what was printed.
"""

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lcdp.datagen.dataset import Dataset, DatasetWriter

CHROMIUM = "/usr/bin/chromium"

# A fake gamepad for the page: Drake's meshcat.html polls navigator.getGamepads() every animation
# frame and sends the first connected pad's rounded axes/buttons whenever they change.
FAKE_GAMEPAD = """
window.__pad = null;
Object.defineProperty(Navigator.prototype, 'getGamepads', {
  configurable: true,
  value: function() { return window.__pad ? [window.__pad] : []; },
});
window.__setPad = function(axes, pressed) {
  const buttons = [];
  for (let i = 0; i < 17; i++) {
    const v = (pressed || []).includes(i) ? 1 : 0;
    buttons.push({value: v, pressed: v > 0.5, touched: v > 0.5});
  }
  window.__pad = {index: 0, id: 'fake pad (STANDARD GAMEPAD)', connected: true, mapping: 'standard',
                  axes: axes, buttons: buttons, timestamp: performance.now()};
};
"""


class Teleop:
    """`lcdp teleop` in a subprocess; its stdout lines are collected as they come."""

    def __init__(self, out: Path, *args: str):
        env = dict(os.environ, LP_NUM_THREADS="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-u", "-m", "lcdp.cli", "teleop", "push-return", "--out", str(out), "--port", "0",
             *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.url = re.match(r"Meshcat: (\S+)$", self.wait_for(r"^Meshcat: ", 90)).group(1)

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float = 30.0, after: int = 0) -> str:
        deadline = time.time() + timeout
        while time.time() < deadline:
            for line in self.lines[after:]:
                if re.search(pattern, line):
                    return line
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"no line matching {pattern!r} in:\n" + "\n".join(self.lines))

    def has(self, pattern: str) -> bool:
        return any(re.search(pattern, line) for line in self.lines)

    def finish(self, timeout: float = 60) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        finally:
            self.kill()

    def kill(self):
        if self._reader is None:
            return
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5)
        self._reader = None
        print("\n".join(["--- lcdp teleop output:", *self.lines]))  # shown by pytest when a test fails


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing (apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True)
        yield b
        b.close()


@pytest.fixture
def teleops():
    started = []
    yield started
    for t in started:
        t.kill()


def open_page(context, url: str, **goto):
    page = context.new_page()
    page.goto(url, **goto)
    return page


def wait_connected(page, timeout_ms=30000):
    """The page's websocket is open and it has received the key buttons from the server."""
    page.wait_for_function(
        "() => window.connection && window.connection.readyState === 1 && "
        "document.body.textContent.includes('Save episode')", timeout=timeout_ms)


def hold(page, key: str, events: int, interval_ms: int = 25):
    """A held key: repeated keydowns (autorepeat), then one keyup."""
    for _ in range(events):
        page.keyboard.down(key)
        page.wait_for_timeout(interval_ms)
    page.keyboard.up(key)


def check_consistent(ds: Dataset):
    """Every episode whole: equal lengths for every key, finite low-dim data, images of the right shape."""
    lengths = ds.episode_lengths()
    for key in ds.keys:
        assert ds.array(key).shape[0] >= ds.n_frames
    for i in range(ds.n_episodes):
        ep = ds.episode(i)
        assert {len(v) for v in ep.values()} == {lengths[i]}
        for key in ("proprio", "action", "state"):
            assert np.all(np.isfinite(ep[key]))
        assert ep["overhead_image"].shape[1:] == (128, 128, 3) and ep["overhead_image"].dtype == np.uint8


def test_keyboard_demo_in_the_browser_is_recorded_in_the_pressed_direction(browser, teleops, tmp_path):
    out = tmp_path / "demo.zarr"
    t = Teleop(out, "--mode", "left", "--seed", "11")
    teleops.append(t)
    assert t.url.startswith("http://localhost:")
    context = browser.new_context(viewport={"width": 1000, "height": 640})
    page = open_page(context, t.url)
    wait_connected(page)
    t.wait_for(r"^browser: 1 tab connected")
    hold(page, "ArrowUp", 30)
    hold(page, "ArrowRight", 20)
    page.wait_for_timeout(800)
    page.keyboard.press("Enter")
    t.wait_for(r"^saved: episode 0 \(")
    mirror = t.wait_for(r"^mirror: ")
    page.keyboard.press("Escape")
    assert t.finish() == 0
    context.close()

    ds = Dataset(out)
    assert ds.n_episodes in (1, 2)
    check_consistent(ds)
    meta = ds.episode_meta(0)
    assert (meta.source, meta.mode, meta.seed) == ("teleop", "left", 11)
    assert meta.info["input"]["key_events"] >= 40
    p = ds.episode(0)["proprio"]
    dx, dy = p[-1] - p[0]
    assert dy > 0.06 and dx > 0.04, (dx, dy)  # up = +y, right = +x (a 5 mm nudge per key event)
    # Up came first: halfway through the ups, the pusher has moved up and not yet right.
    assert p[len(p) // 4, 1] > p[0, 1] + 0.005 and abs(p[len(p) // 4, 0] - p[0, 0]) < 0.005
    if ds.n_episodes == 2:  # a mirror is only kept when it succeeded (a short demo does not)
        m = ds.episode_meta(1)
        assert m.source == "mirror" and m.mirror_of == 0 and m.task_success and m.mode == "right"
    else:
        assert "not mirrored" in mirror or "did NOT succeed" in mirror
    assert t.has(r"^summary: .*\"saved_teleop\": 1")


def test_gamepad_in_the_browser_moves_the_pusher_and_saves(browser, teleops, tmp_path):
    out = tmp_path / "pad.zarr"
    t = Teleop(out, "--mode", "right", "--seed", "3")
    teleops.append(t)
    context = browser.new_context(viewport={"width": 1000, "height": 640})
    context.add_init_script(FAKE_GAMEPAD)
    page = open_page(context, t.url)
    wait_connected(page)
    t.wait_for(r"^browser: 1 tab connected")
    page.wait_for_timeout(500)
    assert not t.has(r"^gamepad: connected")  # no gamepad yet: keyboard only
    page.evaluate("window.__setPad([0.0, 0.0, 0.0, 0.0], [])")  # plugged in mid-session, at rest
    t.wait_for(r"^gamepad: connected")
    page.evaluate("window.__setPad([0.05, 0.08, 0.0, 0.0], [])")  # stick noise inside the dead zone
    page.wait_for_timeout(500)
    assert not t.has(r"^recording:")
    page.evaluate("window.__setPad([-0.9, 0.0, 0.0, 0.0], [])")  # left stick to the left
    t.wait_for(r"^recording:")
    page.wait_for_timeout(1500)
    page.evaluate("window.__setPad([0.0, 0.0, 0.0, 0.0], [])")
    page.wait_for_timeout(500)
    page.evaluate("window.__setPad([0.0, 0.0, 0.0, 0.0], [9])")  # Start saves
    t.wait_for(r"^saved: episode 0 \(")
    page.evaluate("window.__setPad([0.0, 0.0, 0.0, 0.0], [])")
    t.wait_for(r"^mirror: ")
    page.keyboard.press("Escape")
    assert t.finish() == 0
    context.close()

    ds = Dataset(out)
    check_consistent(ds)
    meta = ds.episode_meta(0)
    assert meta.source == "teleop" and meta.mode == "right"
    assert meta.info["input"]["key_events"] == 0 and meta.info["input"]["gamepad_steps"] >= 5
    p = ds.episode(0)["proprio"]
    dx, dy = p[-1] - p[0]
    assert dx < -0.08 and abs(dy) < 0.005, (dx, dy)  # up to 0.15 m/s (less the dead zone) for ~1.5 s


def test_bad_input_does_not_corrupt_the_dataset_and_is_reported(browser, teleops, tmp_path):
    out = tmp_path / "bad.zarr"
    t = Teleop(out, "--mode", "left", "--seed", "20")
    teleops.append(t)
    context = browser.new_context(viewport={"width": 1000, "height": 640})

    # 1. Keys pressed before the page is connected: its websocket is held off, so the page has no
    #    buttons yet and nothing reaches the server; then it is let through (the page reconnects).
    allow = {"ws": False}

    def gate(ws):
        if allow["ws"]:
            ws.connect_to_server()
        else:
            ws.close()

    page = context.new_page()
    page.route_web_socket(re.compile(r"^ws://localhost:\d+/?$"), gate)
    page.goto(t.url)
    page.wait_for_timeout(300)
    hold(page, "ArrowLeft", 10)
    page.keyboard.press("Enter")
    page.keyboard.press("KeyR")
    page.wait_for_timeout(300)
    assert not t.has(r"^browser: ") and not t.has(r"^recording:")
    allow["ws"] = True
    wait_connected(page)
    t.wait_for(r"^browser: 1 tab connected")
    page.wait_for_timeout(500)
    assert not t.has(r"^recording:") and not t.has(r"^saved:") and not t.has(r"seed 21")

    # 2. A tab closed mid-episode: the server says so and pauses; a new tab carries on.
    hold(page, "ArrowRight", 15)
    t.wait_for(r"^recording:")
    page.wait_for_timeout(300)
    n = len(t.lines)
    page.close()
    t.wait_for(r"^browser: no tab connected .*paused", after=n)
    page = open_page(context, t.url)
    wait_connected(page)
    t.wait_for(r"^browser: 1 tab connected", after=n)

    # 3. A second tab: reported; keys from either tab count; Enter in one saves once.
    second = open_page(context, t.url)
    wait_connected(second)
    t.wait_for(r"^browser: another tab connected \(2 open\)")
    hold(second, "ArrowUp", 15)
    page.wait_for_timeout(500)
    page.keyboard.press("Enter")
    t.wait_for(r"^saved: episode 0 \(")
    t.wait_for(r"^mirror: ")
    assert not t.has(r"^saved: episode 1")

    # 4. Killed mid-episode: the saved episode stays whole, the one in progress is lost.
    hold(page, "ArrowDown", 10)
    t.wait_for(r"^recording: seed 21")
    page.wait_for_timeout(500)
    t.proc.send_signal(signal.SIGKILL)
    t.finish()
    context.close()

    ds = Dataset(out)
    assert ds.n_episodes == 1
    check_consistent(ds)
    p = ds.episode(0)["proprio"]
    assert ds.episode_meta(0).seed == 20
    assert p[-1, 0] - p[0, 0] > 0.04 and p[-1, 1] - p[0, 1] > 0.04  # right in tab 1, up in tab 2
    assert ds.episode_meta(0).info["input"]["key_events"] == 30  # the 10 early lefts never arrived
    DatasetWriter(out, dict(ds.attrs))  # and it can be appended to again
    assert Dataset(out).n_episodes == 1
