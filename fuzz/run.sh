#!/usr/bin/env bash
# Runs socpilot's libFuzzer targets, each for a bounded time, and fails if
# any of them crashes. Not part of .ci/run (it needs a nightly toolchain and
# minutes); anyone can run it:
#
#   fuzz/run.sh                    # every target, 60 s each
#   FUZZ_SECONDS=300 fuzz/run.sh   # longer
#   fuzz/run.sh mavlink config     # some targets only
#
# Installs cargo-fuzz into target/fuzz-tools if it is not on PATH. Uses the
# nightly toolchain if rustup has one, else the stable one with
# RUSTC_BOOTSTRAP=1 (cargo-fuzz needs unstable compiler flags).
#
# The committed seeds in fuzz/corpus/<target>/ are read, never written: new
# inputs go to fuzz/corpus-work/<target>/ (ignored by git) and are reused by
# the next run. A crash leaves its input in fuzz/artifacts/<target>/; turn it
# into a regression test in tests/it/untrusted_input.rs and fix it.
#
# Prints one line per target: seconds, executions, crash or not.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
fuzz="${repo}/fuzz"
seconds="${FUZZ_SECONDS:-60}"

if ! [[ "${seconds}" =~ ^[1-9][0-9]*$ ]]; then
  echo "fuzz/run.sh: FUZZ_SECONDS must be a whole number of seconds above 0, got '${seconds}'" >&2
  exit 2
fi

# cargo-fuzz: from PATH, else the project's cache, else installed there.
tools="${repo}/target/fuzz-tools"
if ! command -v cargo-fuzz >/dev/null 2>&1; then
  if [[ ! -x "${tools}/bin/cargo-fuzz" ]]; then
    echo "== installing cargo-fuzz into ${tools}"
    cargo install cargo-fuzz --locked --root "${tools}"
  fi
  export PATH="${tools}/bin:${PATH}"
fi

toolchain=()
if rustup toolchain list 2>/dev/null | grep -q '^nightly'; then
  toolchain=(+nightly)
else
  echo "== no nightly toolchain: using stable with RUSTC_BOOTSTRAP=1"
  export RUSTC_BOOTSTRAP=1
fi

targets=("$@")
if [[ ${#targets[@]} -eq 0 ]]; then
  targets=(mavlink config profile calibration_csv)
fi

# Release build with debug assertions: overflow checks and debug_assert!s
# are part of what is being tested.
flags=(-O -a)
cd "${fuzz}"
echo "== cargo fuzz build ${flags[*]}"
cargo "${toolchain[@]}" fuzz build "${flags[@]}"

logs="${fuzz}/corpus-work/logs"
mkdir -p "${logs}"
failed=0
summary=()
for t in "${targets[@]}"; do
  seeds="${fuzz}/corpus/${t}"
  work="${fuzz}/corpus-work/${t}"
  if [[ ! -d "${seeds}" ]]; then
    echo "fuzz/run.sh: no target '${t}' (no ${seeds})" >&2
    exit 2
  fi
  mkdir -p "${work}" "${fuzz}/artifacts/${t}"
  echo "== ${t}: ${seconds} s"
  log="${logs}/${t}.log"
  status=ok
  # -timeout: one input taking 10 s is a hang, reported as a crash.
  if ! cargo "${toolchain[@]}" fuzz run "${flags[@]}" "${t}" "${work}" "${seeds}" -- \
      -max_total_time="${seconds}" -timeout=10 -rss_limit_mb=2048 \
      -print_final_stats=1 >"${log}" 2>&1; then
    status=CRASH
    failed=1
    tail -n 40 "${log}"
  fi
  execs="$(sed -n 's/^stat::number_of_executed_units: *//p' "${log}" | tail -n 1)"
  summary+=("$(printf '%-16s %6s s %12s execs  %s' "${t}" "${seconds}" "${execs:-?}" "${status}")")
done

echo "== summary (logs in ${logs})"
printf '%s\n' "${summary[@]}"
if [[ ${failed} -ne 0 ]]; then
  echo "fuzz/run.sh: a target crashed; its input is in fuzz/artifacts/" >&2
  exit 1
fi
