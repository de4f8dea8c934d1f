#!/usr/bin/env bash
# The test command of the README: installs what is missing, checks formatting and lints, runs
# every test, then Schemathesis against a real server. PostgreSQL tests run when
# L2RSI_TEST_POSTGRES_URL is set (CI sets it), and say loudly that they were skipped otherwise.
# Benchmarks are compiled and linted by clippy, not run: their figures come from `cargo bench`.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/shared_dir.sh
scripts/setup.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked -- -D warnings
# The build without the simulator (what a service image ships) must compile too.
cargo check --locked --no-default-features
cargo test --workspace --locked --lib --bins --tests
scripts/schemathesis.sh
scripts/clients.sh
scripts/check_deploy.sh
