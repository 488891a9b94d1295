"""Headless Chromium (Debian's) for the driver-display tests, driven over the DevTools protocol."""

import json
import os
import shutil
import socket
import subprocess
import time
import urllib.request

import pytest
from websockets.sync.client import connect


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


DISPLAY_JS = ("JSON.stringify({conn: document.getElementById('connection').textContent,"
              " speed: document.getElementById('speed').textContent,"
              " action: document.getElementById('action').textContent,"
              " ahead: document.getElementById('ahead').textContent,"
              " forecast: document.getElementById('forecast').textContent,"
              " status: document.getElementById('plan-status').textContent,"
              " banner: document.getElementById('banner').className,"
              " journey: document.getElementById('journey').textContent})")


class Chromium:
    """Headless Chromium (Debian's) driven over the DevTools protocol."""

    def __init__(self, tmp_path):
        exe = shutil.which("chromium") or shutil.which("chromium-browser")
        if exe is None:
            if os.environ.get("CI"):
                pytest.fail("chromium is not installed (.ci/run installs Debian's chromium)")
            pytest.skip("chromium not installed (apt-get install chromium)")
        port = free_port()
        self.proc = subprocess.Popen([exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                      f"--remote-debugging-port={port}", "--remote-debugging-address=127.0.0.1",
                                      f"--user-data-dir={tmp_path / 'chromium'}", "--window-size=1100,800",
                                      "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 30
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
                    pages = [t for t in json.loads(r.read()) if t["type"] == "page"]
                if pages:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                self.close()
                pytest.fail("chromium did not open its DevTools port")
            time.sleep(0.3)
        self.ws = connect(pages[0]["webSocketDebuggerUrl"], max_size=None)
        self.next_id = 0

    def call(self, method, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.ws.recv(timeout=30))
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(reply["error"])
                return reply["result"]

    def evaluate(self, expression):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")

    def display(self) -> dict:
        """What the driver display shows now (its main fields, as text)."""
        return json.loads(self.evaluate(DISPLAY_JS) or "{}")

    def close(self):
        if hasattr(self, "ws"):
            self.ws.close()
        self.proc.terminate()
        self.proc.wait(timeout=20)
