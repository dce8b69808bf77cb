#!/usr/bin/env bash
# Regenerate the committed Python code for proto/paca.proto (tests fail when it is stale).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-proto}
"${PYTHON:-.venv/bin/python}" -m grpc_tools.protoc -I proto --python_out="$out" --pyi_out="$out" proto/paca.proto
