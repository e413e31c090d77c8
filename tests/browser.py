"""Headless Chromium for the browser tests (Debian's ``chromium`` package)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--no-first-run",
    "--disable-component-update",
    "--disable-sync",
]


def chromium() -> str | None:
    """Path of the Chromium binary, or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(url: str, out: Path, workdir: Path, size=(800, 600), budget_ms: int | None = 4000,
               timeout=90) -> np.ndarray:
    """Load ``url`` in a fresh headless Chromium profile and return the screenshot as (H, W, 3) uint8."""
    from PIL import Image

    workdir.mkdir(parents=True, exist_ok=True)
    profile = workdir / f"profile-{out.stem}"
    env = dict(os.environ, HOME=str(workdir), XDG_CONFIG_HOME=str(workdir / "config"),
               XDG_CACHE_HOME=str(workdir / "cache"), XDG_RUNTIME_DIR=str(workdir))
    args = [chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}",
            f"--screenshot={out}"]
    if budget_ms is not None:
        args.append(f"--virtual-time-budget={budget_ms}")
    subprocess.run(args + [url], env=env, timeout=timeout, capture_output=True, check=False)
    assert out.exists(), f"chromium wrote no screenshot of {url}"
    return np.asarray(Image.open(out).convert("RGB"))


def colour_pixels(image: np.ndarray, rgb, tolerance: int = 45) -> int:
    """Number of pixels within ``tolerance`` (per channel) of colour ``rgb`` (0-255) or a shade of it."""
    img = image.astype(int)
    target = np.asarray(rgb, dtype=float)
    # allow for lighting: compare the colour direction and require a minimum brightness
    norm = np.linalg.norm(img, axis=2) + 1e-9
    cosine = (img @ target) / (norm * np.linalg.norm(target))
    close = np.all(np.abs(img - target) <= tolerance, axis=2)
    return int(np.sum(close | ((cosine > 0.995) & (norm > 80))))


def dump_dom(url: str, workdir: Path, budget_ms: int = 8000, timeout=120) -> str:
    """The page's DOM after ``budget_ms`` of virtual time in a fresh headless Chromium profile (its scripts ran)."""
    workdir.mkdir(parents=True, exist_ok=True)
    profile = workdir / "profile-dom"
    env = dict(os.environ, HOME=str(workdir), XDG_CONFIG_HOME=str(workdir / "config"),
               XDG_CACHE_HOME=str(workdir / "cache"), XDG_RUNTIME_DIR=str(workdir))
    args = [chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--virtual-time-budget={budget_ms}",
            "--dump-dom", url]
    return subprocess.run(args, env=env, timeout=timeout, capture_output=True, text=True, check=False).stdout
