#!/usr/bin/env bash
# The test command: installs what is missing, builds every binary (the integration tests
# start them), then runs every test. One profile (release) for both, so nothing builds twice.
#
#   deploy/test.sh            every test (what CI runs)
#   deploy/test.sh --quick    the unit and property tests of every crate, and a handful of
#                             live smoke tests (the graph of every manifest, a bad manifest
#                             and a bad rig refused, the frame relay, the Python messages
#                             against the Rust ones, the loop flying a hover from the cameras): a change to one crate, checked in minutes
# Arguments after the full form go to cargo test (a filter, -- --test-threads 1, …).
set -euo pipefail
cd "$(dirname "$0")/.."
quick=0
if [ "${1:-}" = --quick ]; then
  quick=1
  shift
  if [ $# -gt 0 ]; then
    echo "test.sh: --quick takes no more arguments (got '$*'); for a chosen test run cargo test --release -p CRATE FILTER" >&2
    exit 2
  fi
fi
deploy/setup.sh --no-build
cargo build --release --workspace --bins
# the tests that cannot run on this machine say so here (tests/integration/util.rs: skip),
# counted and listed at the end: never a silent pass
skips=$(mktemp "${TMPDIR:-/tmp}/dualcam-test-skips.XXXXXX")
export DUALCAM_TEST_SKIPS="$skips"
report_skips() {
  if [ -s "$skips" ]; then
    echo "test.sh: $(wc -l < "$skips") test(s) could not run on this machine and did not run:" >&2
    sed 's/^/  /' "$skips" >&2
  else
    echo "test.sh: every selected test ran (none skipped for this machine)"
  fi
  rm -f "$skips"
}
trap report_skips EXIT
if [ "$quick" = 1 ]; then
  cargo test --release --workspace --lib --bins
  cargo test --release -p dualcam --test integration -- \
    shape::every_service_declares_its_ports \
    shape::a_miswired_manifest_is_refused \
    shape::a_bad_rig_is_refused \
    relay::every_frame_arrives_once \
    python::the_python_messages_and_ports_are_the_rust_ones_field_by_field \
    live::the_loop_flies_the_vehicle_to_a_hover
else
  # the output is kept, and on a failure each failed test's message is printed again at the
  # very end (a CI log shows its tail: there, not under the backtraces and the chatter)
  log=$(mktemp "${TMPDIR:-/tmp}/dualcam-test-log.XXXXXX")
  status=0
  cargo test --release --workspace "$@" 2>&1 | tee "$log" || status=$?
  if [ "$status" != 0 ]; then
    echo "test.sh: the failures, each failed test's first lines:" >&2
    awk '/^---- .* stdout ----$/ { n = 40; print; next }
         n > 0 && /^stack backtrace:/ { n = 0 }
         n > 0 && !/static storage|Storage \{/ { print substr($0, 1, 400); n-- }' "$log" >&2
  fi
  rm -f "$log"
  exit "$status"
fi
