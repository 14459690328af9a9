#!/usr/bin/env bash
# Wheel smoke test: build qprate's wheel, install it into a fresh virtual environment and use it
# from an empty folder outside the checkout (no PYTHONPATH, no editable install in sight):
# `qprate demo --no-video`, `qprate run` on every shipped scenario (log and figures written), and
# `load_arm` on every shipped model. The lists come from the installed package itself
# (qprate.resources.shipped_scenarios(), qprate.models.SHIPPED).
# Exits 0 when all pass; otherwise non-zero with one line `wheel-smoke: FAILED: ...` (the step's
# output is kept in the named log file).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
tmp="$(mktemp -d "${TMPDIR:-/tmp}/qprate-wheel-smoke.XXXXXX")"
start=$SECONDS

fail() {
  echo "wheel-smoke: FAILED: $1" >&2
  exit 1
}

# step NAME COMMAND...: run COMMAND with its output in $tmp/logs/NAME.log; fail naming the log.
step() {
  local name="$1"
  shift
  local rc=0
  mkdir -p "$tmp/logs"
  "$@" >"$tmp/logs/$name.log" 2>&1 || rc=$?
  if [ "$rc" -ne 0 ]; then
    tail -n 20 "$tmp/logs/$name.log" >&2
    fail "$name (exit status $rc; output in $tmp/logs/$name.log)"
  fi
  echo "wheel-smoke: ok: $name ($((SECONDS - start)) s)"
}

unset PYTHONPATH PYTHONHOME PYTHONSTARTUP
# Build from a clean copy of the sources: no build/ left over from earlier builds (setuptools would
# pack its stale files), no kernel compiled in place (the wheel's must come from setup.py).
mkdir -p "$tmp/src"
tar -C "$repo" -cf - --exclude=./.git --exclude=./build --exclude=./dist --exclude=./out \
  --exclude='*.egg-info' --exclude=__pycache__ --exclude='*.pyc' --exclude='*.so' \
  --exclude=.hypothesis --exclude=.ruff_cache --exclude=.pytest_cache --exclude=.benchmarks . \
  | tar -C "$tmp/src" -xf - || fail "cannot copy the sources to $tmp/src"
cd "$tmp/src"
step build-wheel python -m pip wheel . -w "$tmp/dist" --no-deps --quiet
wheels=("$tmp"/dist/qprate-*.whl)
[ -f "${wheels[0]}" ] || fail "no qprate wheel in $tmp/dist"
step wheel-has-data bash -c "python -m zipfile -l '${wheels[0]}' | grep -q 'qprate/data/scenarios/' \
  && python -m zipfile -l '${wheels[0]}' | grep -q 'qprate/_native/_kernel'"

step make-venv python -m venv "$tmp/venv"
py="$tmp/venv/bin/python"
step install-wheel "$py" -m pip install --quiet "${wheels[0]}" example-robot-data

# From here on: an empty folder outside the checkout, the venv's own interpreter and scripts.
work="$(mktemp -d "$tmp/work.XXXXXX")"
cd "$work"
export PATH="$tmp/venv/bin:$PATH"
where="$("$py" -c 'import pathlib, qprate; print(pathlib.Path(qprate.__file__).resolve().parent)')" \
  || fail "the installed qprate does not import"
case "$where" in
  "$tmp"/venv/*) ;;
  *) fail "the venv imports qprate from $where, not from its own site-packages" ;;
esac
[ "$(command -v qprate)" = "$tmp/venv/bin/qprate" ] || fail "qprate on PATH is $(command -v qprate), not the venv's"

step demo qprate demo --no-video
[ -s "$work/out/demo/summary.txt" ] || fail "qprate demo wrote no out/demo/summary.txt into $work"

scenarios="$("$py" -c 'from qprate.resources import shipped_scenarios
for name, path in shipped_scenarios().items():
    print(name, path, sep="\t")')" || fail "cannot list the shipped scenarios"
[ -n "$scenarios" ] || fail "the installed package ships no scenario"
while IFS=$'\t' read -r name path; do
  case "$path" in "$where"/*) ;; *) fail "scenario $name is read from $path, outside the package" ;; esac
  step "run-$name" qprate run "$path" --out "$work/run/$name" --no-progress
  for file in log.npz joints.png pose_error.png wrench.png solve_time.png; do
    [ -s "$work/run/$name/$file" ] || fail "qprate run $name wrote no $file into $work/run/$name"
  done
done <<<"$scenarios"

step load-models "$py" -c 'import qprate
from qprate.models import SHIPPED
from qprate.sources.reflection import load_hand_controller
for name, prefixes in SHIPPED.items():
    for prefix in prefixes:
        for kind in ("urdf", "mjcf"):
            arm = qprate.load_arm(name, prefix, kind)
            print(name, prefix or "-", kind, arm)
print(load_hand_controller())'

[ -z "$(ls -A "$work" | grep -v '^out$\|^run$')" ] || fail "files were written outside the output folders in $work"
echo "wheel-smoke: passed in $((SECONDS - start)) s ($(echo "$scenarios" | wc -l) scenarios)"
rm -rf "$tmp"
