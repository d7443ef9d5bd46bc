"""Screenshot an HTML file (e.g. a run's report.html) to PNG with headless Chromium.

    python -m eval.render REPORT.html OUT.png [--width 1400] [--height 6000]

Needs a `chromium` (or `chromium-browser`, `google-chrome`) on PATH; Debian: `apt-get install chromium`.
Headless Chromium screenshots the window, not the whole page, so ``height`` is the height of the
image: make it tall enough for the page (the rest is cut off).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class ChromiumNotFound(RuntimeError):
    pass


def find_chromium() -> str:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    raise ChromiumNotFound(f"no headless browser found on PATH (looked for {', '.join(BROWSERS)}); "
                           "on Debian/Ubuntu: apt-get install -y chromium")


def render_html_to_png(html: str | Path, png: str | Path, width: int = 1400, height: int = 6000,
                       timeout_s: float = 120.0) -> Path:
    """Render the HTML file ``html`` to ``png`` (width x height CSS pixels) and return the PNG path."""
    html = Path(html).resolve()
    png = Path(png).resolve()
    if not html.is_file():
        raise FileNotFoundError(html)
    browser = find_chromium()
    png.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="sparsead-chromium-") as profile:
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
               "--disable-dev-shm-usage", "--no-first-run", f"--user-data-dir={profile}",
               f"--window-size={int(width)},{int(height)}", f"--screenshot={png}", html.as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0 or not png.is_file():
        raise RuntimeError(f"chromium failed (exit {proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return png


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.render", description=__doc__.split("\n")[0])
    parser.add_argument("html")
    parser.add_argument("png")
    parser.add_argument("--width", type=int, default=1400)
    parser.add_argument("--height", type=int, default=6000)
    args = parser.parse_args(argv)
    try:
        out = render_html_to_png(args.html, args.png, args.width, args.height)
    except (ChromiumNotFound, FileNotFoundError, RuntimeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
