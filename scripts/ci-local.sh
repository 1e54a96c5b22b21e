#!/usr/bin/env bash
# Runs the CI script locally, as CI does (CI=true, no standard input).
set -euo pipefail
cd "$(dirname "$0")/.."
CI=true bash .ci/run </dev/null
