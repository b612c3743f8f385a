#!/usr/bin/env bash
# Browser test of the dashboard: installs what is missing (Chromium, playwright-core), builds
# and starts the daemon on a fresh database and a free port, runs dashboard.mjs, stops the
# daemon. The screenshot lands in target/dashboard.png.
#
# Usage: tests/e2e/run.sh          (from anywhere; needs Node 20, cargo, and apt-get or Chromium)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
chromium="${CHROMIUM:-/usr/bin/chromium}"

if [ ! -x "$chromium" ]; then
  echo "installing chromium" >&2
  sudo=""
  if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq chromium
fi

if [ ! -d "$here/node_modules/playwright-core" ]; then
  echo "installing playwright-core" >&2
  (cd "$here" && npm install --no-save --no-audit --no-fund playwright-core@1)
fi

cd "$root"
cargo build --release --locked

tmp="$(mktemp -d)"
port="${COCOA_E2E_PORT:-$(node -e 'const s=require("net").createServer().listen(0,"127.0.0.1",()=>{console.log(s.address().port);s.close()})')}"
url="http://127.0.0.1:$port"
pid=""
cleanup() {
  if [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null; then
    kill "$pid"
    wait "$pid" 2>/dev/null || true
  fi
  rm -rf "$tmp"
}
trap cleanup EXIT

# `cargo run` replaces itself with the daemon on Unix, so $pid is the daemon's.
cargo run --release --locked -- serve --db "$tmp/cocoa.db" --addr "127.0.0.1:$port" >"$tmp/daemon.log" 2>&1 &
pid=$!

for _ in $(seq 1 100); do
  if curl -fsS "$url/healthz" >/dev/null 2>&1; then break; fi
  if ! kill -0 "$pid" 2>/dev/null; then
    echo "the daemon exited:" >&2
    cat "$tmp/daemon.log" >&2
    exit 1
  fi
  sleep 0.2
done
curl -fsS "$url/healthz" >/dev/null

status=0
COCOA_URL="$url" CHROMIUM="$chromium" node "$here/dashboard.mjs" || status=$?
if [ "$status" -ne 0 ]; then
  echo "--- daemon log" >&2
  tail -n 50 "$tmp/daemon.log" >&2
  echo "e2e: 0 passed, 1 failed"
else
  echo "e2e: 1 passed, 0 failed"
fi
exit "$status"
