#!/usr/bin/env bash
# Run the whole test suite (sets the workspace up first when it is missing or stale).
#   ./scripts/test.sh                 everything
#   ./scripts/test.sh -k consensus    extra arguments go to pytest
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "$ROOT/scripts/env.sh"
# An isolated DDS domain per run, and discovery kept on this host, so parallel runs and other
# ROS graphs on the network never meet the test graph.
export ROS_DOMAIN_ID="${SLIP_TEST_DOMAIN_ID:-$(( (RANDOM % 80) + 10 ))}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export PYTHONDONTWRITEBYTECODE=1
cd "$ROOT"
TEST_DIRS=(test)
for d in src/*/test; do [ -d "$d" ] && TEST_DIRS+=("$d"); done
exec python -m pytest -p no:cacheprovider "${TEST_DIRS[@]}" "$@"
