#!/usr/bin/env bash
# Screenshots of a Rerun recording as Rerun's web viewer shows it, for checking a layout by eye where no display
# is (docs/runtime.md "Rerun views"; docs/bench_view.png and docs/bench_view_ablations.png were made this way):
#
#   bash scripts/view_screenshot.sh REC.rrd OUT_PREFIX [WAIT_S]
#
# writes OUT_PREFIX.png (the first tab of the first episode, as it opens) and OUT_PREFIX_ablations.png (its second
# tab clicked: training seeds and ablations), 1600x1000. Serves the recording with `rerun --serve-web` on loopback
# and drives headless Chromium (WebGL on SwiftShader) with Playwright; neither is a dependency of the project:
# `apt-get install chromium` and `pip install playwright` into any Python (PLAYWRIGHT_PYTHON names it, default
# python3; `playwright install` is not needed, the system's Chromium is used). The native viewer does not help on a
# machine without a GPU: under Xvfb it draws nothing on lavapipe and stops on llvmpipe's OpenGL (no R32Float target).
# WAIT_S (default 90) is how long the page gets to load the recording before the first shot.
set -euo pipefail
HERE="$(cd "$(dirname "$0")/.." && pwd)"
REC="$(realpath "${1:?usage: view_screenshot.sh REC.rrd OUT_PREFIX [WAIT_S]}")"
OUT="$(realpath -m "${2:?usage: view_screenshot.sh REC.rrd OUT_PREFIX [WAIT_S]}")"
WAIT="${3:-90}"
RERUN="${RERUN:-$HERE/.venv/bin/rerun}"
PY="${PLAYWRIGHT_PYTHON:-python3}"
CHROMIUM="${CHROMIUM:-/usr/bin/chromium}"
[ -f "$REC" ] || { echo "view_screenshot: $REC: no such recording" >&2; exit 2; }
[ -x "$CHROMIUM" ] || { echo "view_screenshot: $CHROMIUM: no Chromium (apt-get install chromium, or set CHROMIUM)" >&2; exit 2; }
"$PY" -c "import playwright" 2>/dev/null || { echo "view_screenshot: $PY has no playwright (pip install playwright, or set PLAYWRIGHT_PYTHON)" >&2; exit 2; }
free_port() { "$PY" -c "import socket; s=socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])"; }
GRPC=$(free_port); WEB=$(free_port)
LOG="$(mktemp)"
# A process group of its own: the venv's `rerun` is a Python launcher whose child, the viewer binary, would
# outlive a kill of the launcher alone and go on serving (and spinning) after the script.
setsid "$RERUN" --serve-web --bind 127.0.0.1 --port "$GRPC" --web-viewer-port "$WEB" --renderer webgl "$REC" \
    >"$LOG" 2>&1 &
server=$!
trap 'kill -- -$server 2>/dev/null || true; wait 2>/dev/null; rm -f "$LOG"' EXIT
until grep -q "Hosting a web-viewer" "$LOG"; do
    kill -0 $server 2>/dev/null || { cat "$LOG" >&2; exit 1; }
    sleep 0.5
done
URL="http://127.0.0.1:$WEB/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A$GRPC%2Fproxy&renderer=webgl"
"$PY" - "$URL" "$OUT" "$WAIT" "$CHROMIUM" <<'PY'
import sys
import time

from playwright.sync_api import sync_playwright

url, out, wait, chromium = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
# The flags keep Chromium off the network (this machine's is closed) and give WebGL a software device.
flags = ["--no-sandbox", "--no-first-run", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--disable-quic", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
with sync_playwright() as p:
    browser = p.chromium.launch(executable_path=chromium, headless=True, args=flags)
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    page.goto(url)
    time.sleep(wait)
    page.screenshot(path=f"{out}.png")
    page.mouse.click(215, 78)  # the second tab's title, right of "main models"
    time.sleep(wait / 3)
    page.screenshot(path=f"{out}_ablations.png")
    browser.close()
PY
echo "wrote $OUT.png and ${OUT}_ablations.png"
