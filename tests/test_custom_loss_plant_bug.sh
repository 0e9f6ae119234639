#!/bin/sh
# examples/custom_loss --plant-bug must fail (exit 1) with a report that names the wrong entries.
# Usage: test_custom_loss_plant_bug.sh path/to/custom_loss
out=$("$1" --plant-bug 2>&1)
status=$?
echo "$out"
[ "$status" -eq 1 ] || { echo "expected exit status 1, got $status"; exit 1; }
echo "$out" | grep -q 'FAILED.*wrong entr' || { echo "no FAILED report naming wrong entries"; exit 1; }
echo "$out" | grep -q 'planted bug was caught' || { echo "no final line"; exit 1; }
