"""Headless Chromium for the viewer's tests and benchmark: load a page in Debian's
``chromium``, speaking the DevTools protocol over ``--remote-debugging-pipe`` (fds 3 and 4,
NUL-separated JSON), so no websocket client is needed. WebGL runs on SwiftShader, Chromium's
CPU renderer (``--headless=new`` gives WebGL2 in software)."""

from __future__ import annotations

import base64
import os
from pathlib import Path

CHROMIUM_FLAGS = (
    "--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader", "--no-first-run", "--no-default-browser-check",
    "--disable-extensions", "--disable-background-networking", "--disable-sync",
    "--disable-component-update", "--disable-default-apps", "--mute-audio", "--hide-scrollbars",
)


def find_chromium() -> str | None:
    import shutil

    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if path := shutil.which(name):
            return path
    return None


class HeadlessPage:
    """One headless Chromium with one page, driven over the DevTools pipe.

    ``errors`` collects console errors, uncaught exceptions and error-level log entries of the
    page; ``messages`` every console call and log entry, whatever its level; ``requests`` the
    URL of every request the browser made. Use as a context manager; ``load(url)`` waits for
    ``window.viewerReady``."""

    def __init__(self, size: tuple[int, int] = (480, 320), chromium: str | None = None, timeout: float = 60.0):
        import subprocess
        import tempfile

        self.size, self.timeout = size, timeout
        self.errors: list[str] = []
        self.messages: list[str] = []
        self.requests: list[str] = []
        self._id = 0
        self._buf = b""
        self._profile = tempfile.TemporaryDirectory(prefix="scenic-usd-chromium-", ignore_cleanup_errors=True)
        exe = chromium or find_chromium()
        if exe is None:
            raise FileNotFoundError("chromium is not installed")
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()

        def _fds():  # the child reads commands on fd 3 and writes replies on fd 4
            import fcntl

            # Out of the way first (either may be 3 or 4 already), then into place, inheritable
            # (os.pipe's fds are not: the other ends and the parent's copies close on exec).
            r, w = (fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in (to_child_r, from_child_w))
            for src, dst in ((r, 3), (w, 4)):
                os.dup2(src, dst, inheritable=True)

        self.proc = subprocess.Popen(
            [exe, *CHROMIUM_FLAGS, "--remote-debugging-pipe", f"--user-data-dir={self._profile.name}",
             f"--window-size={size[0]},{size[1]}", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            preexec_fn=_fds, close_fds=False)  # close_fds would close 3 and 4 again
        os.close(to_child_r)
        os.close(from_child_w)
        try:
            target = next(t for t in self.send("Target.getTargets")["targetInfos"] if t["type"] == "page")
            self.session = self.send("Target.attachToTarget", targetId=target["targetId"], flatten=True)["sessionId"]
            for method in ("Runtime.enable", "Log.enable", "Page.enable", "Network.enable"):
                self.send(method, session=True)
            self.send("Emulation.setDeviceMetricsOverride", session=True, width=size[0], height=size[1],
                      deviceScaleFactor=1, mobile=False)
        except BaseException:
            self.close()
            raise

    # -- protocol
    def send(self, method: str, session: bool = False, **params) -> dict:
        import json

        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = self.session
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        while True:
            reply = self._read()
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self._event(reply)

    def _read(self) -> dict:
        import json
        import select
        import time

        deadline = time.monotonic() + self.timeout
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._from_child], [], [], left)[0]:
                raise TimeoutError("chromium did not answer")
            chunk = os.read(self._from_child, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium exited")
            self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def _event(self, msg: dict) -> None:
        method, p = msg.get("method"), msg.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p["args"])
            self.messages.append(f"console.{p['type']}: {text}")
            if p["type"] in ("error", "assert"):
                self.errors.append(f"console.{p['type']}: {text}")
        elif method == "Runtime.exceptionThrown":
            d = p["exceptionDetails"]
            text = "exception: " + d.get("exception", {}).get("description", d.get("text", ""))
            self.messages.append(text)
            self.errors.append(text)
        elif method == "Network.requestWillBeSent":
            self.requests.append(p["request"]["url"])
        elif method == "Log.entryAdded":
            e = p["entry"]
            text = f"log.{e['level']}: {e['text']} ({e.get('url', '')})"
            self.messages.append(text)
            if e["level"] == "error":
                self.errors.append(text)

    # -- page
    def evaluate(self, expression: str, await_promise: bool = False):
        r = self.send("Runtime.evaluate", session=True, expression=expression, returnByValue=True,
                      awaitPromise=await_promise)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails'].get('text')}")
        return r["result"].get("value")

    def wait_for(self, expression: str, timeout: float | None = None):
        """Poll ``expression`` until it is truthy; returns its value."""
        import time

        deadline = time.monotonic() + (timeout or self.timeout)
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            if self.errors:
                raise RuntimeError("the page failed: " + "; ".join(self.errors))
            time.sleep(0.05)
        raise TimeoutError(f"{expression} stayed false for {timeout or self.timeout:g} s")

    def load(self, url: str) -> float:
        """Navigate to ``url`` and wait until the viewer has drawn its first frame; returns
        ``window.viewerLoadMs`` (milliseconds from navigation start to that frame). The page is
        loaded afresh, also when only ``url``'s hash differs from the page shown."""
        self.send("Page.navigate", session=True, url="about:blank")
        self.wait_for("location.href === 'about:blank' && document.readyState === 'complete'")
        self.send("Page.navigate", session=True, url=url)
        self.wait_for("window.viewerReady === true && document.readyState === 'complete'")
        return float(self.evaluate("window.viewerLoadMs"))

    def settle(self) -> None:
        """Wait two animation frames (whatever changed is drawn and presented)."""
        self.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))", await_promise=True)

    def screenshot(self):
        """The page as an (H, W, 3) uint8 array."""
        import io

        import numpy as np
        from PIL import Image

        png = base64.b64decode(self.send("Page.captureScreenshot", session=True, format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))

    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                try:
                    os.write(self._to_child, b'{"id": 0, "method": "Browser.close"}\0')
                    self.proc.wait(5)
                except Exception:  # no answer: end it
                    self.proc.kill()
                    self.proc.wait(5)
        finally:
            for fd in (self._to_child, self._from_child):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._profile.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def measure_load(page_html: str | os.PathLike, repeats: int = 3, size: tuple[int, int] = (640, 480)) -> dict:
    """Load ``page_html`` from file:// in headless Chromium ``repeats`` times (a fresh page each
    time); returns {"load_ms": [...], "timings": [window.viewerTimings, ...] (milliseconds from
    navigation start to: scripts parsed, GLB parsed, scene built, first frame), "errors": [...],
    "bytes": size of the file}."""
    url = Path(page_html).resolve().as_uri()
    times, timings = [], []
    with HeadlessPage(size) as page:
        for _ in range(repeats):
            times.append(page.load(url + "#paused=1"))
            timings.append(page.evaluate("window.viewerTimings"))
        errors = list(page.errors)
    return {"load_ms": times, "timings": timings, "errors": errors, "bytes": Path(page_html).stat().st_size}
