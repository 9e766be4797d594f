#!/usr/bin/env bash
# Run an FMU in the native ecos host (see run_native.py / docs/fmi-build.md).
#   tools/native_host/run.sh FMU --input in.csv --output out.csv [--param T=0.1 ...]
#   tools/native_host/run.sh --install
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
exec "${PYTHON:-python3}" "$here/run_native.py" "$@"
