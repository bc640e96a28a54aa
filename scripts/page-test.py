#!/usr/bin/env python3
"""The operator page in headless Chromium, against `morphd demo`.

Drives Chromium over the DevTools protocol (websocket-client), clicks what an operator
clicks and checks the DOM: live data, E-stop (the full-width red state, never "ok"),
reset, a flight case, the homing confirmation, an 800 px wide layout, timestamps in the
log; then kills the daemon and checks that the page says "connection lost" within 2 s
and greys its values; starts it again with an API token and checks that the page asks
for it before showing anything as live, and is live again once it has it.

Usage: page-test.py MORPHD_BINARY OUT_DIR   (screenshots go to OUT_DIR)
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request

import websocket  # websocket-client

MORPHD, OUT = sys.argv[1], sys.argv[2]
os.makedirs(OUT, exist_ok=True)
checks = 0


def check(cond, what):
    global checks
    if not cond:
        raise SystemExit(f"page-test: FAILED: {what}")
    checks += 1
    print(f"page-test: ok: {what}", flush=True)


def start_demo(listen, env=None, command=("demo",)):
    work = tempfile.mkdtemp(prefix="morphd-page-")
    p = subprocess.Popen([MORPHD, *command, "--listen", listen], cwd=work, stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True, env=env)
    t0 = time.time()
    for line in p.stdout:
        if line.startswith("operator page on http://"):
            url = line.split(" on ", 1)[1].strip()
            break
        if time.time() - t0 > 60:
            raise SystemExit("page-test: the demo did not start in 60 s")
    else:
        raise SystemExit("page-test: the demo ended before serving")
    # Keep its stdout drained.
    import threading
    threading.Thread(target=lambda: [None for _ in p.stdout], daemon=True).start()
    return p, url


def find_chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    raise SystemExit("page-test: no Chromium found (scripts/test.sh installs the Debian package chromium)")


class Page:
    def __init__(self, ws):
        self.ws, self.next_id = ws, 0

    def call(self, method, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise SystemExit(f"page-test: {method}: {msg['error']}")
                return msg.get("result", {})

    def eval(self, expr):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise SystemExit(f"page-test: script error in {expr!r}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait(self, expr, seconds, what):
        t0 = time.time()
        while time.time() - t0 < seconds:
            if self.eval(expr):
                check(True, f"{what} (after {time.time() - t0:.2f} s)")
                return time.time() - t0
            time.sleep(0.05)
        state = self.eval("JSON.stringify({live: document.body.dataset.live, conn: $('conn').textContent, "
                          "mode: $('mode').textContent, msg: $('msg').textContent, estate: $('estate').textContent})")
        raise SystemExit(f"page-test: FAILED: {what} within {seconds} s; the page: {state}")

    def mouse_click(self, element_id):
        """A real mouse click at the element's centre (what a dialog can block; a
        script's element.click() it cannot)."""
        box = self.eval(f"(() => {{ const r = $('{element_id}').getBoundingClientRect(); "
                        "return [r.left + r.width / 2, r.top + r.height / 2]; })()")
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=box[0], y=box[1], button="left", clickCount=1)

    def key(self, key, code, key_code):
        for kind in ("keyDown", "keyUp"):
            self.call("Input.dispatchKeyEvent", type=kind, key=key, code=code, windowsVirtualKeyCode=key_code)

    def screenshot(self, name):
        import base64
        time.sleep(0.3)  # the plots redraw at 5 Hz: the picture shows the state just checked
        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        path = os.path.join(OUT, name)
        with open(path, "wb") as f:
            f.write(data)
        check(len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n", f"screenshot {path} ({len(data)} bytes)")


def main():
    # Chromium first: its start-up burst must not compete with the demo's real-time loop.
    profile = tempfile.mkdtemp(prefix="morphd-chromium-")
    chrome = subprocess.Popen([find_chromium(), "--headless=new", "--no-sandbox", "--disable-gpu",
                               "--no-first-run", "--remote-debugging-port=0", f"--user-data-dir={profile}",
                               "--window-size=800,1100", "about:blank"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    demo = None
    try:
        port_file = os.path.join(profile, "DevToolsActivePort")
        for _ in range(300):
            if os.path.exists(port_file) and open(port_file).read().strip():
                break
            time.sleep(0.1)
        port = open(port_file).read().split()[0]
        targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
        ws_url = next(t["webSocketDebuggerUrl"] for t in targets if t["type"] == "page")
        page = Page(websocket.create_connection(ws_url, timeout=30, suppress_origin=True))
        page.call("Page.enable")
        demo, url = start_demo("127.0.0.1:0")
        listen = url.removeprefix("http://").rstrip("/")
        page.call("Emulation.setDeviceMetricsOverride", width=800, height=1100, deviceScaleFactor=1, mobile=False)
        page.call("Page.navigate", url=url)
        page.wait("document.body && document.body.dataset.live === 'true'", 20, "the page goes live")
        page.wait("$('mode').textContent === 'flight_case 19'", 10, "the demo's flight case 19 is shown")
        check(not page.eval("$('conn').classList.contains('on')"), "no connection banner while live")
        page.wait("document.querySelectorAll('#plots canvas').length === 4", 2, "a plot per drive")
        page.wait("samples.length > 20", 5, "the plots have data")
        check(page.eval("document.documentElement.scrollWidth") <= 800, "no horizontal scrolling at 800 px")
        check(page.eval("(b => b.scrollWidth <= b.clientWidth)(document.querySelector('.tablebox'))"),
              "the drive table fits 800 px")
        check(page.eval(r"/\[\d+\.\d{3} s\]/.test($('log').textContent)"), "event log lines carry timestamps")
        check(page.eval("getComputedStyle(document.querySelector('header')).position") == "sticky",
              "the E-stop bar stays in view")
        check("Esc" in page.eval("$('estop').textContent"), "the E-STOP button shows its key")
        # Plots a crew can read: the y range follows the data (flight case 19 is 0.3-0.5 mm,
        # the old fixed +-3 mm made it a few pixels), and holds the values shown.
        page.wait("samples.length > 40 && plotRange.length === 4", 5, "the plots are drawn")
        rng = page.eval("plotRange")
        lvdt = page.eval("lastStatus.drives.map(d => d.lvdt_mm)")
        for i, (lo, hi) in enumerate(rng):
            check(0.2 - 1e-9 <= hi - lo < 1.0, f"drive {i + 1}'s plot spans {hi - lo:.3f} mm (autoscaled, >= 0.2 mm)")
            check(lo <= lvdt[i] <= hi, f"drive {i + 1}'s LVDT {lvdt[i]} mm is inside its plot's range")
        check(page.eval("$('case').value") == "19", "the flight-case selector shows the active case")
        check("0.477" in page.eval("$('dy').value"), "manual dY is pre-filled with the present setpoints")
        check("mode flight_case" in page.eval("$('history').textContent"), "the event history shows the mode change")
        page.screenshot("page-live.png")

        page.eval("$('estop').click()")
        page.wait("$('mode').textContent === 'estop' && $('estate').classList.contains('on')", 3,
                  "E-stop: the full-width red state")
        check(page.eval("$('estate').textContent.startsWith('E-STOP')"), "the E-stop state names itself")
        check(page.eval("getComputedStyle($('estate')).backgroundColor") == "rgb(214, 39, 40)", "and it is red")
        page.wait("$('msg').textContent.includes('E-STOP taken')", 3, "the reply says the E-stop was taken")
        check(not page.eval("/\\bok\\b|done \\(mode/.test($('msg').textContent)"), "no 'ok' while in E-stop")
        page.screenshot("page-estop.png")

        check(page.eval("$('history').textContent.includes('E-stop by the operator')"),
              "the event history has the E-stop")
        # The reset from elsewhere (another console): the E-stop ended, its message goes.
        urllib.request.urlopen(urllib.request.Request(url + "api/reset", data=b"{}", method="POST",
                                                      headers={"content-type": "application/json"}))
        page.wait("$('mode').textContent === 'manual' && !$('estate').classList.contains('on')", 15,
                  "reset: manual, the E-stop state gone")
        page.wait("!$('msg').textContent.includes('E-STOP')", 2, "the E-stop message cleared with its cause")
        # A "done" never stands under a fault (checked on the page's own logic with the
        # status as it is and one drive faulted: the demo has no fault to show).
        page.eval("say('done (mode manual)', 'ok', 'done'); "
                  "render(Object.assign({}, lastStatus, {drives: lastStatus.drives.map((d, i) => "
                  "i === 1 ? Object.assign({}, d, {fault: 'EMCY 0x8611'}) : d)}))")
        check(page.eval("$('msg').textContent") == "", "a green 'done' clears when a fault appears")
        page.eval("$('mode-flight_case').click()")
        page.wait("$('mode').textContent === 'flight_case'", 3, "flight-case mode")
        page.wait("$('case').options.length > 1", 3, "the flight-case table is offered")
        page.eval("$('case').value = '20'; $('case-go').click()")
        page.wait("$('mode').textContent === 'flight_case 20'", 3, "flight case 20 taken")

        page.eval("$('mode-homing').click()")
        page.wait("$('confirm').open", 2, "homing asks first")
        check("PRESENT position its zero" in page.eval("$('confirm-text').textContent"), "and says what it does")
        page.eval("$('confirm-no').click()")
        time.sleep(0.3)
        check(page.eval("$('mode').textContent") == "flight_case 20", "cancelled: nothing happened")

        # The E-STOP under an open confirmation, by a real mouse click (a modal dialog
        # made it dead: the wing kept moving), then by the Esc key.
        page.eval("$('mode-homing').click()")
        page.wait("$('confirm').open", 2, "homing asks again")
        page.mouse_click("estop")
        page.wait("$('mode').textContent === 'estop'", 3, "a mouse click on E-STOP under the dialog stops the wing")
        check(not page.eval("$('confirm').open"), "and cancels the confirmation")
        page.eval("$('reset').click()")
        page.wait("$('mode').textContent === 'manual'", 15, "reset again")
        page.eval("$('mode-homing').click()")
        page.wait("$('confirm').open", 2, "homing asks once more")
        page.key("Escape", "Escape", 27)
        page.wait("$('mode').textContent === 'estop'", 3, "Esc stops the wing, the dialog open")
        page.eval("$('reset').click()")
        page.wait("$('mode').textContent === 'manual'", 15, "reset once more")

        demo.send_signal(signal.SIGKILL)
        demo.wait()
        took = page.wait("$('conn').classList.contains('on') && $('conn').textContent.includes('CONNECTION LOST')"
                         " && document.body.dataset.live === 'false'", 2.5, "daemon killed: 'connection lost'")
        check(took <= 2.0, f"shown within 2 s ({took:.2f} s)")
        check(page.eval("getComputedStyle(document.querySelector('#drives')).color") == "rgb(153, 153, 153)",
              "the values are greyed")
        page.mouse_click("estop")
        page.wait("$('msg').textContent.includes('NOT delivered')", 3, "an E-stop to a dead daemon says NOT delivered")
        page.screenshot("page-lost.png")

        env = dict(os.environ, MORPHD_API_TOKEN="0123456789abcdef")
        demo, _ = start_demo(listen, env)
        page.wait("$('token-box').classList.contains('on') && document.body.dataset.live === 'false'", 15,
                  "with a token required the page asks for it and shows nothing as live")
        page.eval("$('reset').click()")
        page.wait("$('msg').textContent.includes('API token')", 3, "a request without the token says so")
        page.eval("$('token').value = '0123456789abcdef'; $('token-go').click()")
        page.wait("document.body.dataset.live === 'true' && !$('conn').classList.contains('on')", 10,
                  "with the token: live again, the banner cleared")
        page.wait("$('msg').textContent === ''", 2, "the NOT delivered and token messages cleared with their causes")

        # A service restart (run --wait-for-reset): the page says why it waits and shows the
        # skin (LVDT and position) before anything is enabled.
        demo.kill()
        demo.wait()
        demo, _ = start_demo(listen, env, ("run", "--bus", "mem", "--wait-for-reset"))
        page.wait("document.body.dataset.live === 'true' && $('estate').textContent.includes('restarted')", 20,
                  "after a restart: E-STOP, restarted, press Reset")
        check("by the operator" not in page.eval("$('estate').textContent"), "not 'by the operator'")
        page.wait("[...document.querySelectorAll('#drives tr')].every(r => /\\d\\.\\d{3}/.test(r.children[3].textContent))",
                  10, "LVDT readings before the reset")
        check(page.eval("[...document.querySelectorAll('#drives tr')].every(r => r.children[1].textContent.startsWith('switch on disabled'))"),
              "from disabled drives")
        page.screenshot("page-restarted.png")
        page.eval("$('reset').click()")
        page.wait("$('mode').textContent === 'manual'", 15, "Reset enables them")
        print(f"page-test: {checks} checks passed", flush=True)
    finally:
        chrome.kill()
        if demo:
            demo.kill()


main()
