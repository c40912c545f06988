"""Regenerate `teleop/meshcat_screenshot.png`: a teleop session in headless Chromium, mid-demo.

    python -m lcdp.teleop.screenshot [--out teleop/meshcat_screenshot.png] [--chromium /usr/bin/chromium]

Starts `lcdp teleop push-return` on a throwaway dataset, opens the page, opens the control panel,
nudges the pusher, takes the screenshot and quits (Escape). Needs the `playwright` package and a
Chromium binary (it never downloads browsers).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lcdp.teleop.screenshot")
    parser.add_argument("--out", default=str(Path(__file__).with_name("meshcat_screenshot.png")))
    parser.add_argument("--chromium", default="/usr/bin/chromium")
    parser.add_argument("--task", default="push-return")
    args = parser.parse_args(argv)
    from PIL import Image
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen([sys.executable, "-u", "-m", "lcdp.cli", "teleop", args.task, "--out",
                                 f"{tmp}/shot.zarr", "--port", "0", "--mode", "left", "--seed", "2"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        lines: list[str] = []
        threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True).start()
        try:
            deadline = time.time() + 90
            url = None
            while url is None and time.time() < deadline:
                url = next((m.group(1) for m in map(lambda s: re.match(r"Meshcat: (\S+)", s), lines) if m), None)
                time.sleep(0.1)
            if url is None:
                raise SystemExit("teleop did not print its URL:\n" + "".join(lines))
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=args.chromium, headless=True)
                page = browser.new_page(viewport={"width": 1100, "height": 660})
                page.goto(url)
                page.wait_for_function("() => window.connection && window.connection.readyState === 1 && "
                                       "document.body.textContent.includes('Save episode')")
                page.get_by_text("Open Controls").click()
                page.get_by_text("Scene", exact=True).click()  # fold the scene tree so the status shows
                for key, n in (("ArrowLeft", 22), ("ArrowUp", 34)):
                    for _ in range(n):
                        page.keyboard.down(key)
                        page.wait_for_timeout(30)
                    page.keyboard.up(key)
                page.wait_for_timeout(1500)
                png = Path(tmp) / "raw.png"
                page.screenshot(path=str(png))
                page.keyboard.press("Escape")
                browser.close()
            image = Image.open(png).convert("RGB").quantize(colors=128, method=Image.Quantize.MEDIANCUT)
            image.save(args.out, optimize=True)
            print(f"wrote {args.out} ({Path(args.out).stat().st_size // 1024} KB)")
        finally:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
