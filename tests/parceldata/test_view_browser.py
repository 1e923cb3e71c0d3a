"""`view --web` in a real browser (slow): headless Chromium must draw the scene, not the loading screen.

Needs Debian's ``chromium`` (``apt-get install chromium``) and the ``browser`` extra (playwright for
Python; its own browser download is not used). Chromium renders WebGL in software (SwiftShader).
Set ``PARCELDATA_SCREENSHOT=docs/img/viewer.png`` to keep the screenshot.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = os.environ.get("PARCELDATA_CHROMIUM", "/usr/bin/chromium")
FLAGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--no-sandbox",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 800}
DEADLINE_S = 240
SHOT_TIMEOUT_MS = 120_000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _read(path: Path) -> np.ndarray:
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_COLOR)[..., ::-1]


def _near(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 12) -> int:
    """Pixels of an (H, W, 3) screenshot within ``tol`` of ``rgb`` in every channel."""
    return int((np.abs(img[..., :3].astype(int) - np.array(rgb)) <= tol).all(axis=-1).sum())


def drawn(img: np.ndarray) -> dict[str, int]:
    """What of the scene a screenshot shows: pixels of the box category colour (the ground-truth and
    matched boxes), of the missed-parcel yellow, of the pickable dots; and the screenshot's colour count.

    The loading screen has none of these colours: it is a dark page with the rerun logo.
    """
    from parceldata.viz.rerun_log import CATEGORY_COLORS, MISSED_COLOR, PICKABLE_COLOR

    return {"box": _near(img, CATEGORY_COLORS["box"]), "missed": _near(img, MISSED_COLOR),
            "pickable": _near(img, PICKABLE_COLOR),
            "colours": len(np.unique(img[..., :3].reshape(-1, 3) // 8, axis=0))}


def _scene_drawn(d: dict[str, int]) -> bool:
    return d["box"] > 300 and d["missed"] > 100 and d["pickable"] > 20 and d["colours"] > 200


@pytest.mark.slow
def test_view_web_draws_the_scene_in_chromium(tmp_path):
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no Chromium at {CHROMIUM} (Debian: apt-get install chromium; or set PARCELDATA_CHROMIUM)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                                   "(pip install -e '.[browser]'; no `playwright install` needed)")
    from parceldata.testing import make_toy_dataset, planted_predictions

    data = make_toy_dataset(tmp_path / "scene", n_scenes=1, seed=3, size=(640, 480), n_boxes=10)
    res, _, _ = planted_predictions(data)
    (tmp_path / "pred.json").write_text(json.dumps(res))
    web, grpc = _free_port(), _free_port()
    exe = Path(sys.executable).with_name("parceldata")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "parceldata"]
    proc = subprocess.Popen([*cmd, "view", str(data), "--pred", str(tmp_path / "pred.json"), "--web",
                             "--web-port", str(web), "--grpc-port", str(grpc)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "RERUN_ANALYTICS": "0"})
    shot = tmp_path / "viewer.png"
    try:
        line = proc.stdout.readline()
        assert line.startswith("web viewer: http://localhost:"), line
        url = line.split()[2]
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            try:
                page = browser.new_page(viewport=VIEWPORT)
                page.goto(url, wait_until="commit")
                # Software WebGL on a busy machine: a screenshot may wait long for a frame.
                page.set_default_timeout(SHOT_TIMEOUT_MS)
                page.screenshot(path=str(tmp_path / "loading.png"))
                t0 = time.monotonic()
                while time.monotonic() - t0 < DEADLINE_S:
                    time.sleep(5)
                    try:
                        page.screenshot(path=str(shot))
                    except sync_api.TimeoutError:
                        continue
                    if _scene_drawn(drawn(_read(shot))):
                        time.sleep(5)  # let the last views settle before the kept screenshot
                        page.screenshot(path=str(shot))
                        break
            finally:
                browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    first = drawn(_read(tmp_path / "loading.png"))
    assert not _scene_drawn(first), f"the first screenshot already shows the scene? {first}"
    final = drawn(_read(shot))
    assert _scene_drawn(final), f"no scene after {DEADLINE_S} s: {final} (loading screen: {first})"
    keep = os.environ.get("PARCELDATA_SCREENSHOT")
    if keep:
        Path(keep).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, keep)
