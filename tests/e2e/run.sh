#!/usr/bin/env bash
# Browser test of the dashboard: installs what is missing (Chromium, playwright-core), builds
# the daemon (the debug profile: the page needs no speed, and CI's tests have built it already),
# creates two API tokens on a fresh database with the CLI (`write` for the script's own API
# calls, `read` for the page), starts the daemon on it and a free port, runs dashboard.mjs
# with the tokens in its environment, stops the daemon. The screenshots land in
# target/dashboard.png (mission page) and target/dashboard-token.png (token form).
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
cargo build --locked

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

# `cocoa token create` prints the secret alone on one line of stdout.
new_token() {
  local name="$1" scope="$2" out
  if ! out="$(cargo run --quiet --locked -- token create --name "$name" --scope "$scope" --db "$tmp/cocoa.db")"; then
    echo "cocoa token create --name $name --scope $scope failed" >&2
    return 1
  fi
  if ! [[ "$out" =~ ^cocoa_[0-9a-f]{16}_[0-9a-f]{64}$ ]]; then
    echo "cocoa token create --scope $scope printed $(printf '%s' "$out" | wc -l) newline(s) and $(printf '%s' "$out" | wc -c) bytes, not one cocoa_<16 hex>_<64 hex> line" >&2
    return 1
  fi
  printf '%s' "$out"
}
write_token="$(new_token e2e-script write)" || { echo "e2e: 0 passed, 1 failed"; exit 1; }
read_token="$(new_token e2e-dashboard read)" || { echo "e2e: 0 passed, 1 failed"; exit 1; }

# `cargo run` replaces itself with the daemon on Unix, so $pid is the daemon's.
cargo run --locked -- serve --db "$tmp/cocoa.db" --addr "127.0.0.1:$port" >"$tmp/daemon.log" 2>&1 &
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
COCOA_URL="$url" CHROMIUM="$chromium" COCOA_E2E_WRITE_TOKEN="$write_token" COCOA_E2E_READ_TOKEN="$read_token" \
  node "$here/dashboard.mjs" || status=$?
if [ "$status" -ne 0 ]; then
  echo "--- daemon log" >&2
  tail -n 50 "$tmp/daemon.log" >&2
  echo "e2e: 0 passed, 1 failed"
else
  echo "e2e: 1 passed, 0 failed"
fi
exit "$status"
