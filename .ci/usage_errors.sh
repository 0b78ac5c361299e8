#!/usr/bin/env bash
# Usage errors after the README's user install (no extras): each must exit with code 2 and
# print no traceback. Guards against an undeclared dependency (click) on the error path.
# Run from the repository root with the user install's `rarrl-des` on PATH.
set -u
fail=0
check() {
  local out rc
  out=$("$@" 2>&1); rc=$?
  if [ "$rc" -ne 2 ] || grep -q "Traceback" <<<"$out"; then
    echo "usage-error check failed (rc=$rc): $*" >&2
    echo "$out" >&2
    fail=1
  fi
}
S=scenarios/budget_shock.yaml
check rarrl-des run "$S" --episodes 0
check rarrl-des run "$S" --workers 0
check rarrl-des run "$S" --no-such-option
check rarrl-des trace "$S"
check rarrl-des validate no/such/file.yaml
check rarrl-des run "$S" --set llm.latency.inflaton=2
exit $fail
