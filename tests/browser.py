"""A headless Chromium for the browser tests (Debian's package, installed when missing), and a
small DevTools-protocol client to drive a page: evaluate script in it, click, take screenshots."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = "/usr/bin/chromium"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run")
NO_NETWORK = ("--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9", "--proxy-bypass-list=<-loopback>")
# Chromium has deprecated its automatic fall-back to software WebGL; where it no longer falls
# back, this opts in (WebGL for plotly's 3-D surfaces, on a machine without a GPU).
SOFTWARE_WEBGL = ("--enable-unsafe-swiftshader", "--use-angle=swiftshader")


def chromium() -> str:
    found = CHROMIUM if os.access(CHROMIUM, os.X_OK) else shutil.which("chromium")
    if found:
        return found
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        pytest.skip("Chromium is not installed (/usr/bin/chromium) and cannot be: not root, or no apt-get")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    tail = ""
    for cmd in (["apt-get", "install", "-y", "-q", "chromium"], ["apt-get", "update", "-q"],
                ["apt-get", "install", "-y", "-q", "chromium"]):
        try:
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        except subprocess.TimeoutExpired:
            pytest.skip(f"Chromium could not be installed: {' '.join(cmd)} timed out")
        tail = (done.stdout + done.stderr)[-400:]
        if cmd[1] == "install" and done.returncode == 0 and os.access(CHROMIUM, os.X_OK):
            return CHROMIUM
    pytest.skip(f"Chromium could not be installed with apt-get install -y chromium: {tail.strip()}")


class Page:
    """One Chromium page driven over the DevTools protocol (a websocket), headless."""

    def __init__(self, profile: Path, *extra: str) -> None:
        from websockets.sync.client import connect

        self.proc = subprocess.Popen([chromium(), *FLAGS, *extra, f"--user-data-dir={profile}",
                                      "--remote-debugging-port=0", "--window-size=1400,1800", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)  # its helpers are its group: stopped with it
        port = None
        deadline = time.monotonic() + 60
        assert self.proc.stderr is not None
        while port is None and time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line and self.proc.poll() is not None:
                raise RuntimeError("chromium exited before it listened")
            m = re.search(r"DevTools listening on ws://127.0.0.1:(\d+)/", line)
            if m:
                port = int(m.group(1))
        if port is None:
            raise RuntimeError("chromium did not say where it listens")
        import threading

        # keep reading what it logs: a full pipe would block it
        threading.Thread(target=lambda f=self.proc.stderr: [None for _ in f], daemon=True).start()
        import urllib.request

        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            target = next(t for t in json.loads(r.read()) if t["type"] == "page")
        self._conn = connect(target["webSocketDebuggerUrl"], max_size=None, open_timeout=20)
        self.ws = self._conn.__enter__()  # websockets wants its connection used as a context manager
        self._id = 0
        self.call("Page.enable")
        self.call("Runtime.enable")
        self.errors: list[str] = []

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=60))
            if msg.get("method") == "Runtime.exceptionThrown":
                self.errors.append(json.dumps(msg["params"]["exceptionDetails"])[:500])
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return dict(msg.get("result", {}))

    def eval(self, expression: str) -> Any:
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression[:80]}: {r['exceptionDetails']}")
        return r.get("result", {}).get("value")

    def goto(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def wait(self, expression: str, timeout: float = 30.0, what: str = "") -> Any:
        deadline = time.monotonic() + timeout
        last = ""
        while time.monotonic() < deadline:
            try:
                got = self.eval(expression)
            except RuntimeError as e:  # the page is still loading (no body yet), or not there yet
                got, last = None, str(e)[:300]
            if got:
                return got
            time.sleep(0.2)
        raise AssertionError(f"timed out waiting for {what or expression}" + (f" (last: {last})" if last else ""))

    def screenshot(self, path: Path) -> Path:
        data = self.call("Page.captureScreenshot", format="png", captureBeyondViewport=True)["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        try:
            self._conn.__exit__(None, None, None)
        finally:
            try:
                os.killpg(self.proc.pid, 9)  # the browser and every helper process it started
            except ProcessLookupError:
                pass
            self.proc.wait(timeout=10)
            if self.proc.stderr is not None:
                self.proc.stderr.close()
