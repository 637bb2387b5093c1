"""Screenshots of a pour's and a search's recording as rerun's web viewer opens them (issue 20).

Makes a small pour (``warpgrain pluviate``, 100 grains, ``--preset fast``) and a small search
(``python -m optimize``, 8 pours of 40 grains, so its points have packings and decoded grains;
``--stand-in`` for the analytic stand-in, seconds instead of minutes), or takes the .rrd files
given; serves each to rerun's own web viewer (``rerun FILE --serve-web``, the rerun-sdk's CLI);
opens it in headless Chromium through Playwright, WebGL on SwiftShader (no GPU needed); waits
until the viewer has loaded the data and the picture has stopped changing; and saves a PNG of the
default layout (the time cursor on the last frame: the settled pile, the final surrogate):

    python benchmarks/review_screenshots.py                 # docs/review_pour.png, docs/review_search.png
    python benchmarks/review_screenshots.py --pour runs/p1/packing.rrd --search runs/s/search.rrd

Needs Chromium (Debian: ``apt-get install chromium``) and Playwright (``pip install playwright`` or
``pip install -e '.[shots]'``; its own browser download is not used). On a 2-core box under load:
the pour ~15 s, the search ~3.5 min (~15 s with ``--stand-in``), each screenshot ~40 s (software
WebGL).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM_ARGS = [
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--no-sandbox",
]
"""Chromium flags: WebGL through ANGLE on SwiftShader (CPU), which rerun's viewer accepts."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run(cmd: list[str], log: Path) -> float:
    """Run ``cmd``, its output to ``log``; raise with the log's tail on failure; seconds taken."""
    t0 = time.perf_counter()
    with log.open("w") as f:
        rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT)
    if rc != 0:
        tail = log.read_text()[-2000:]
        raise SystemExit(f"{' '.join(cmd)} exited {rc}:\n{tail}")
    return time.perf_counter() - t0


def make_pour(work: Path, shape: str, n: int) -> Path:
    out = work / "pour"
    warpgrain = shutil.which("warpgrain") or str(Path(sys.executable).with_name("warpgrain"))
    cmd = [warpgrain, "pluviate", "--shape", shape, "--n", str(n), "--preset", "fast"]
    dt = run([*cmd, "--no-progress", "--out", str(out)], work / "pour.log")
    print(f"pour: warpgrain {' '.join(cmd[1:])}: {dt:.0f} s", flush=True)
    return out / "packing.rrd"


def make_search(work: Path, budget: int, n: int, stand_in: bool) -> Path:
    out = work / "search"
    cmd = ["python", "-m", "optimize", "--budget", str(budget)]
    cmd += ["--stand-in"] if stand_in else ["--n", str(n)]
    dt = run([sys.executable, *cmd[1:], "--no-progress", "--out", str(out)], work / "search.log")
    print(f"search: {' '.join(cmd)}: {dt:.0f} s", flush=True)
    return out / "search.rrd"


@contextlib.contextmanager
def serve(rrd: Path, log: Path):
    """``rerun RRD --serve-web`` on free ports; yields the viewer's URL with the data's address."""
    web, grpc = free_port(), free_port()
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    cmd = [rerun, str(rrd), "--serve-web", "--web-viewer-port", str(web), "--port", str(grpc)]
    with log.open("w") as f:
        # Its own process group: the `rerun` on PATH is a Python wrapper that runs the viewer
        # binary as a child, which outlived a terminate() sent to the wrapper alone.
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{web}", timeout=2).read(64)
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit(f"rerun --serve-web did not start:\n{log.read_text()[-2000:]}") from None
                time.sleep(0.5)
        data = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        yield f"http://127.0.0.1:{web}/?url={data}"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)


def screenshot(browser, url: str, png: Path, size: tuple[int, int], settle: float, timeout: float) -> float:
    """Open ``url``, wait until the canvas shows the same picture for ``settle`` s (at least 8 s
    after load, so the data has streamed in), save it to ``png``; seconds until it settled."""
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    t0 = time.monotonic()
    page.goto(url, wait_until="load")
    page.wait_for_selector("canvas", timeout=timeout * 1000)
    last, since = b"", time.monotonic()
    while True:
        time.sleep(1.0)
        shot = page.screenshot()
        now = time.monotonic()
        digest = hashlib.sha1(shot).digest()
        if digest != last:
            last, since = digest, now
        elif now - since >= settle and now - t0 >= 8.0:
            break
        if now - t0 > timeout:
            print(f"  {png.name}: still changing after {timeout:.0f} s; saving the last frame", flush=True)
            break
    png.parent.mkdir(parents=True, exist_ok=True)
    png.write_bytes(shot)
    page.close()
    return time.monotonic() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pour", type=Path, help="a packing .rrd to show (default: make one)")
    ap.add_argument("--search", type=Path, help="a search .rrd to show (default: make one)")
    ap.add_argument("--shape", default="data/examples/ellipse_A05.csv", help="grain of the pour made")
    ap.add_argument("--n", type=int, default=100, help="grains in the pour made (default 100)")
    ap.add_argument("--budget", type=int, default=8, help="evaluations of the search made (default 8)")
    ap.add_argument("--search-n", type=int, default=40, help="grains per pour of the search made")
    ap.add_argument("--stand-in", action="store_true", help="search the analytic stand-in, no pours")
    ap.add_argument("--out", type=Path, default=ROOT / "docs", help="folder of the PNGs (default docs/)")
    ap.add_argument("--size", default="1600x900", help="browser viewport, WxH pixels")
    ap.add_argument("--chromium", default="/usr/bin/chromium", help="Chromium executable")
    ap.add_argument("--settle", type=float, default=4.0, help="seconds the picture must stay unchanged")
    ap.add_argument("--timeout", type=float, default=180.0, help="seconds at most per screenshot")
    args = ap.parse_args()

    from playwright.sync_api import sync_playwright

    size = tuple(int(v) for v in args.size.lower().split("x"))
    git = ["git", "-C", str(ROOT)]
    commit = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout
    dirty = subprocess.run(
        [*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
    )
    print(
        f"{time.strftime('%Y-%m-%d %H:%M')}, commit {commit.strip() or '?'}"
        + (" (tracked files modified)" if dirty.stdout.strip() else ""),
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix="review_shots_") as tmp:
        work = Path(tmp)
        pour = args.pour or make_pour(work, args.shape, args.n)
        search = args.search or make_search(work, args.budget, args.search_n, args.stand_in)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=args.chromium, args=CHROMIUM_ARGS)
            try:
                for name, rrd in (("review_pour.png", pour), ("review_search.png", search)):
                    with serve(rrd, work / f"{name}.serve.log") as url:
                        dt = screenshot(browser, url, args.out / name, size, args.settle, args.timeout)
                    print(f"{args.out / name}: {rrd.name} shown, settled after {dt:.0f} s", flush=True)
            finally:
                browser.close()


if __name__ == "__main__":
    main()
