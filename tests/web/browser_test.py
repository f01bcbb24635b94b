#!/usr/bin/env python3
"""Headless-Chromium test of the dashboard of a running `usv sitl`.

    browser_test.py BASE_URL TOKEN [--out DIR] [--chromium PATH] [--timeout S]

Drives Debian's `chromium` through the Chrome DevTools protocol (the
`websocket-client` package, pinned in tests/web/requirements.txt; no
browser download). Through the page itself it:

1. loads the dashboard (token passed as `/#token=...`, kept in localStorage),
   waits for the live telemetry to draw the boat marker;
2. uploads a trajectory file with the page's upload box ("start at once"
   ticked) and checks that GET /api/trajectory changed (new revision, kind
   `lissajous`);
3. presses Arm and AUTO, and checks that the boat marker moves on the map
   (by more than 0.5 m in the marker's own data, and its SVG transform changes);
4. fails on any uncaught JavaScript exception in the page;
5. saves a screenshot, `dashboard.png`, under the run folder (--out, default
   runs/web-<time>/).

Prints one line per check and a closing `N passed, N failed`; exit status 0
only when all passed.
"""

import argparse
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request

import websocket  # websocket-client

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--window-size=1600,1000",
    "--remote-debugging-port=0",
]

# A figure-eight the default boat can follow (peak speed 2 pi 6 / 40 = 0.94 m/s).
TRAJECTORY = {
    "kind": "lissajous",
    "amplitude_north_m": 6.0,
    "amplitude_east_m": 6.0,
    "period_north_s": 80.0,
    "period_east_s": 40.0,
    "center": {"north": 0.0, "east": 0.0},
}


class Failure(Exception):
    """A check failed."""


class Cdp:
    """A minimal Chrome DevTools protocol client over one page target."""

    def __init__(self, ws_url, timeout_s=10.0):
        self.ws = websocket.create_connection(ws_url, timeout=timeout_s, suppress_origin=True)
        self.next_id = 0
        self.events = []

    def call(self, method, params=None, timeout_s=15.0):
        self.next_id += 1
        msg_id = self.next_id
        self.ws.send(json.dumps({"id": msg_id, "method": method, "params": params or {}}))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.ws.settimeout(max(0.05, deadline - time.monotonic()))
            try:
                msg = json.loads(self.ws.recv())
            except websocket.WebSocketTimeoutException:
                break
            if msg.get("id") == msg_id:
                if "error" in msg:
                    raise Failure(f"CDP {method}: {msg['error']}")
                return msg.get("result", {})
            if "method" in msg:
                self.events.append(msg)
        raise Failure(f"CDP {method}: no answer within {timeout_s} s")

    def evaluate(self, expr):
        r = self.call("Runtime.evaluate", {"expression": expr, "returnByValue": True, "awaitPromise": True})
        if "exceptionDetails" in r:
            raise Failure(f"page script {expr!r} threw: {r['exceptionDetails']}")
        return r.get("result", {}).get("value")

    def pump(self):
        """Collects pending events without blocking long."""
        self.ws.settimeout(0.05)
        try:
            while True:
                msg = json.loads(self.ws.recv())
                if "method" in msg:
                    self.events.append(msg)
        except (websocket.WebSocketTimeoutException, BlockingIOError):
            pass

    def exceptions(self):
        self.pump()
        return [e for e in self.events if e["method"] == "Runtime.exceptionThrown"]

    def close(self):
        try:
            self.ws.close()
        except Exception:  # noqa: BLE001 - closing is best effort
            pass


def http_json(url, timeout_s=5.0):
    with urllib.request.urlopen(url, timeout=timeout_s) as r:
        return json.loads(r.read().decode())


def wait_for(what, fn, timeout_s, period_s=0.25):
    """Polls fn() until it returns a truthy value; raises Failure naming `what`."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        try:
            last = fn()
        except Failure:
            raise
        except Exception as e:  # noqa: BLE001 - keep polling, report the last error
            last = e
        if last and not isinstance(last, Exception):
            return last
        time.sleep(period_s)
    raise Failure(f"timed out after {timeout_s} s waiting for {what} (last: {last!r})")


def start_chromium(binary, profile):
    proc = subprocess.Popen(
        [binary, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    port_file = os.path.join(profile, "DevToolsActivePort")

    def port():
        if proc.poll() is not None:
            raise Failure(f"chromium exited with {proc.returncode}")
        if os.path.exists(port_file):
            with open(port_file) as f:
                first = f.readline().strip()
            return int(first) if first else None
        return None

    p = wait_for("chromium's DevTools port", port, 30)
    return proc, p


def page_ws_url(port):
    def find():
        for t in http_json(f"http://127.0.0.1:{port}/json/list"):
            if t.get("type") == "page" and t.get("webSocketDebuggerUrl"):
                return t["webSocketDebuggerUrl"]
        return None

    return wait_for("a page target", find, 15)


def boat_position(cdp):
    return cdp.evaluate(
        "(() => { const b = document.getElementById('boat');"
        " if (!b || b.getAttribute('visibility') !== 'visible' || b.dataset.north === undefined) return null;"
        " return {north: +b.dataset.north, east: +b.dataset.east, transform: b.getAttribute('transform')}; })()"
    )


def run(args):
    base = args.base_url.rstrip("/")
    out = args.out or os.path.join("runs", time.strftime("web-%Y%m%dT%H%M%S"))
    os.makedirs(out, exist_ok=True)
    results = []

    def check(name, fn):
        t0 = time.monotonic()
        try:
            detail = fn()
            results.append((name, True))
            print(f"PASS {name} ({time.monotonic() - t0:.1f} s){': ' + detail if detail else ''}", flush=True)
        except Failure as e:
            results.append((name, False))
            print(f"FAIL {name}: {e}", flush=True)

    profile = tempfile.mkdtemp(prefix="usv-chromium-")
    proc = None
    cdp = None
    try:
        proc, port = start_chromium(args.chromium, profile)
        cdp = Cdp(page_ws_url(port))
        cdp.call("Page.enable")
        cdp.call("Runtime.enable")
        cdp.call("DOM.enable")
        cdp.call("Page.navigate", {"url": f"{base}/#token={args.token}"})

        def loaded():
            wait_for("the dashboard script", lambda: cdp.evaluate("typeof uploadTrajectory === 'function'"), args.timeout)
            title = cdp.evaluate("document.title")
            if title != "USV autopilot":
                raise Failure(f"page title {title!r}")
            return f"title {title!r}"

        check("dashboard loads", loaded)

        def live():
            wait_for("the live badge", lambda: cdp.evaluate("document.getElementById('conn').textContent") == "live", args.timeout)
            pos = wait_for("the boat marker", lambda: boat_position(cdp), args.timeout)
            return f"boat at N {pos['north']:.2f} E {pos['east']:.2f}"

        check("telemetry draws the boat", live)


        before = http_json(f"{base}/api/trajectory")

        def upload():
            path = os.path.join(profile, "figure8.json")
            with open(path, "w") as f:
                json.dump(TRAJECTORY, f)
            doc = cdp.call("DOM.getDocument")
            node = cdp.call("DOM.querySelector", {"nodeId": doc["root"]["nodeId"], "selector": "#traj-file"})
            cdp.call("DOM.setFileInputFiles", {"nodeId": node["nodeId"], "files": [path]})
            cdp.evaluate("document.getElementById('traj-start').checked = true")
            clicks = {"n": 0, "at": 0.0}

            def changed():
                # The vehicle refuses to start a trajectory (409) until its
                # estimator has a position: press Upload again every 5 s.
                if time.monotonic() - clicks["at"] > 5.0:
                    cdp.evaluate("document.getElementById('traj-upload').click()")
                    clicks["n"] += 1
                    clicks["at"] = time.monotonic()
                now = http_json(f"{base}/api/trajectory")
                act = now.get("active") or {}
                old = before.get("active") or {}
                if act.get("kind") == "lissajous" and act.get("revision") != old.get("revision"):
                    return now
                return None

            now = wait_for("GET /api/trajectory to show the upload", changed, args.timeout)
            msg = wait_for(
                "the page to report the upload accepted",
                lambda: (lambda m: m if "accepted" in (m or "") else None)(
                    cdp.evaluate("document.getElementById('traj-msg').textContent")
                ),
                args.timeout,
            )
            rev = str(now["active"]["revision"])

            def drawn():
                p = cdp.evaluate(
                    "(() => { const p = document.getElementById('ref-path');"
                    " return {rev: p.dataset.revision, n: p.getAttribute('points').trim().split(/\\s+/).length}; })()"
                )
                return p if p and p["rev"] == rev and p["n"] > 10 else None

            d = wait_for("the page to draw the new reference path", drawn, args.timeout)
            return f"active revision {rev} after {clicks['n']} click(s), page: {msg!r}, {d['n']} path points drawn"

        check("upload through the page changes GET /api/trajectory", upload)

        def moves():
            start = wait_for("the boat marker", lambda: boat_position(cdp), args.timeout)

            def armed_auto():
                st = http_json(f"{base}/api/status")
                if not st["armed"]:
                    cdp.evaluate("document.getElementById('arm').click()")
                    return None
                if st["mode"] != "AUTO":
                    cdp.evaluate("document.querySelector('#modes button[data-mode=AUTO]').click()")
                    return None
                return st

            wait_for("armed in AUTO (pressing Arm and AUTO on the page)", armed_auto, args.timeout, period_s=1.0)

            def moved():
                p = boat_position(cdp)
                if p is None:
                    return None
                d = ((p["north"] - start["north"]) ** 2 + (p["east"] - start["east"]) ** 2) ** 0.5
                return (d, p) if d > 0.5 and p["transform"] != start["transform"] else None

            d, p = wait_for("the boat marker to move 0.5 m", moved, args.timeout)
            return f"moved {d:.2f} m to N {p['north']:.2f} E {p['east']:.2f}"

        check("boat marker moves", moves)

        def no_exceptions():
            exc = cdp.exceptions()
            if exc:
                details = [e["params"]["exceptionDetails"].get("text", "") for e in exc]
                raise Failure(f"{len(exc)} uncaught exception(s): {details[:3]}")
            return None

        check("no JavaScript exceptions", no_exceptions)

        def backfilled():
            # Reopened once the vehicle has run a while, the page's plots
            # must start where GET /api/telemetry/history starts (the last
            # minute), not at the first live snapshot after opening.
            def history_span():
                h = http_json(f"{base}/api/telemetry/history")
                return h if h and h[-1]["time_s"] - h[0]["time_s"] >= 3.0 else None

            wait_for("3 s of telemetry history", history_span, args.timeout)
            cdp.evaluate("window.__beforeReload = true")
            cdp.call("Page.reload")
            first = wait_for(
                "points in the thrust plot of the reopened page",
                lambda: cdp.evaluate(
                    "(!window.__beforeReload && typeof plots !== 'undefined' && plots[1].data.length)"
                    " ? plots[1].data[0].t : null"
                ),
                args.timeout,
            )
            hist = http_json(f"{base}/api/telemetry/history")
            oldest, newest = hist[0]["time_s"], hist[-1]["time_s"]
            if newest - first < 2.0 or first > oldest + 0.5:
                raise Failure(
                    f"the reopened page's plots start at t = {first:.1f} s, the history at {oldest:.1f} s"
                    f" (now {newest:.1f} s): not backfilled"
                )
            return f"plots from t = {first:.1f} s, history {oldest:.1f} .. {newest:.1f} s"

        check("plots backfill the last minute", backfilled)

        def screenshot():
            time.sleep(1.0)  # let the plots fill a little
            shot = cdp.call("Page.captureScreenshot", {"format": "png"})
            path = os.path.join(out, "dashboard.png")
            with open(path, "wb") as f:
                f.write(base64.b64decode(shot["data"]))
            size = os.path.getsize(path)
            if size < 10_000:
                raise Failure(f"screenshot {path} is only {size} bytes")
            return f"{path} ({size} bytes)"

        check("screenshot saved", screenshot)
    except Failure as e:
        results.append(("set-up", False))
        print(f"FAIL set-up: {e}", flush=True)
    finally:
        if cdp:
            cdp.close()
        if proc:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
        shutil.rmtree(profile, ignore_errors=True)

    passed = sum(1 for _, ok in results if ok)
    failed = len(results) - passed
    print(f"{passed} passed, {failed} failed")
    return 0 if failed == 0 and passed > 0 else 1


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base_url", help="e.g. http://127.0.0.1:8080")
    ap.add_argument("token", help="the API bearer token")
    ap.add_argument("--out", help="run folder for the screenshot (default runs/web-<time>)")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "chromium", help="browser binary")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds each wait may take")
    args = ap.parse_args()
    try:
        http_json(f"{args.base_url.rstrip('/')}/api/status")
    except (urllib.error.URLError, OSError) as e:
        print(f"FAIL set-up: no API at {args.base_url}: {e}\n0 passed, 1 failed")
        return 1
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
