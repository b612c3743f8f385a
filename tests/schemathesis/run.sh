#!/usr/bin/env bash
# Contract fuzzing: schemathesis generates requests from openapi.yaml against a real daemon on a
# fresh database, authenticated with an admin token, and checks that no answer is a 5xx, that
# every answer matches its documented schema and that every status is documented. Installs
# schemathesis (PyPI) if missing.
#
# Usage: tests/schemathesis/run.sh [extra st options]   (needs python3 with pip, cargo)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"

if ! command -v st >/dev/null 2>&1; then
  echo "installing schemathesis" >&2
  python3 -m pip install --quiet --disable-pip-version-check 'schemathesis>=4,<5'
fi

cd "$root"
cargo build --locked --bin cocoa
cocoa="${CARGO_TARGET_DIR:-$root/target}/debug/cocoa"

tmp="$(mktemp -d)"
port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')"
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

secret="$("$cocoa" token create --name schemathesis-admin --scope admin --db "$tmp/cocoa.db" 2>/dev/null)"
COCOA_LOG=warn "$cocoa" serve --addr "127.0.0.1:$port" --db "$tmp/cocoa.db" 2>"$tmp/daemon.log" &
pid=$!
for _ in $(seq 1 100); do
  if python3 -c "import urllib.request,sys; urllib.request.urlopen('$url/healthz', timeout=1)" 2>/dev/null; then
    break
  fi
  sleep 0.1
done

# A fixed seed: the same requests every run (a failure reproduces). One worker: schemathesis's
# workers are threads, and CPython 3.11 before 3.11.8 keeps the AST constructor's recursion
# counter per interpreter, so two threads parsing at once (Hypothesis describes lambdas with
# `ast.parse`) fail with "SystemError: AST constructor recursion depth mismatch" (CPython
# gh-106905), an error of the tool, not of the daemon.
st run openapi.yaml --url "$url" -H "Authorization: Bearer $secret" \
  --checks not_a_server_error,response_schema_conformance,status_code_conformance \
  --max-examples 50 --workers 1 --seed 20261215 "$@" || {
  echo "schemathesis found failures; the daemon's log:" >&2
  tail -50 "$tmp/daemon.log" >&2
  exit 1
}
