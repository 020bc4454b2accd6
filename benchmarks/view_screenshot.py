"""The README's screenshot of the live view: the prism experiment watched in headless Chromium.

    MUJOCO_GL=egl .venv/bin/python -m benchmarks.view_screenshot [--out docs/figures/live-view.png]

Runs ``aicub experiment prism`` (lockstep, its own router), starts ``aicub view`` on that
router once the experiment's deployment file names it, opens the page in headless Chromium
(``support/browser.py``) and takes the screenshot once ``--trials`` trials have started (their
marks on the page's event list), then stops both.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from deploy.deployment import AICUB, load
from deploy.harness import free_port, listening, wait_until
from support.browser import Browser

EVENTS = "document.getElementById('event-list').textContent"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures/live-view.png"))
    parser.add_argument("--trials", type=int, default=3, help="trials started before the shot")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        experiment = subprocess.Popen([*AICUB, "experiment", "prism", "--quiet", "--out", tmp])
        view = None
        try:
            files = wait_until("the deployment file", lambda: list(out.glob("*.toml")), 60.0)
            endpoint = load(files[0]).router.listen[0]
            port = free_port()
            command = [*AICUB, "view", "--connect", endpoint, "--port", str(port)]
            view = subprocess.Popen(command)
            wait_until("the view's page", lambda: listening(port), 120.0)
            with Browser(1600, 900) as browser:
                browser.open(f"http://127.0.0.1:{port}/")
                mark = f"trial {args.trials - 1}"
                wait_until(mark, lambda: mark in (browser.evaluate(EVENTS) or ""), 600.0, 1.0)
                time.sleep(3.0)  # the reach under way
                args.out.write_bytes(browser.screenshot())
            print(f"wrote {args.out}")
        finally:
            for process in (view, experiment):
                if process is not None and process.poll() is None:
                    process.terminate()
                    process.wait(60)
    return 0


if __name__ == "__main__":
    sys.exit(main())
