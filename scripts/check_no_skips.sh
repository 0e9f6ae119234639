#!/usr/bin/env bash
# Fails when the last ctest run in a build folder skipped any test (exit code 77: shared data or
# PyTorch missing). CI installs everything and has the shared data, so there a skip means that a
# parity check silently did not run. Reads the JUnit file scripts/test.sh has ctest write.
#   usage: scripts/check_no_skips.sh [build-dir]   (default build)
set -euo pipefail
cd "$(dirname "$0")/.."
junit="${1:-build}/ctest-junit.xml"
[ -f "$junit" ] || { echo "check_no_skips: $junit not found (run scripts/test.sh first)" >&2; exit 1; }
/usr/bin/python3 - "$junit" <<'PY'
import sys, xml.etree.ElementTree as ET
root = ET.parse(sys.argv[1]).getroot()
cases = root.iter("testcase")
skipped = []
total = 0
for case in cases:
    total += 1
    if case.find("skipped") is not None or case.get("status") == "notrun":
        out = (case.findtext("system-out") or "").strip().splitlines()
        why = next((l for l in reversed(out) if "skip" in l.lower()), out[-1] if out else "no output")
        skipped.append((case.get("name"), why))
for name, why in skipped:
    print(f"check_no_skips: skipped: {name}: {why}", file=sys.stderr)
if total == 0:
    print(f"check_no_skips: {sys.argv[1]} lists no tests", file=sys.stderr)
    sys.exit(1)
if skipped:
    print(f"check_no_skips: {len(skipped)} of {total} tests were skipped; CI must run them all", file=sys.stderr)
    sys.exit(1)
print(f"check_no_skips: all {total} tests ran")
PY
