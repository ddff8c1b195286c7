#!/usr/bin/env bash
# Builds, in release, everything the test stages run: every library (the FMU's cdylib too),
# binary, test and example of the workspace, in ONE feature resolution.
#
# Why not `cargo build --release --workspace`: it resolves the dependencies' features without
# the dev-dependencies, `cargo test` with them (criterion and proptest turn on features of
# serde, regex, getrandom, either), so the tests would rebuild about 30 crates (evsil-dbc and
# everything above it) a second time, and the binaries under test would not be the ones the
# Rust tests ran. Building the test targets here makes the one resolution include them: the
# `cargo test` stage and scripts/vm/ci.sh then compile nothing. Used by scripts/test.sh and
# scripts/vm/ci.sh; extra arguments go to cargo (e.g. -q).
set -euo pipefail
cd "$(dirname "$0")/.."
exec cargo build --release --workspace --lib --bins --tests --examples "$@"
