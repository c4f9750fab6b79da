#!/usr/bin/env bash
# The TLS/mTLS test of tests/security.rs (`tls_client_talks_to_tls_router`), built with
# the `tls` feature. Without the feature `cargo test` lists that test as ignored; this
# script builds and runs it. It makes the test certificates itself (openssl:
# scripts/make_test_certs.sh into target/test-certs) and fails, with the reason, where
# they cannot be made.
#
#   bash scripts/tls_test.sh
#
# Cost: the feature turns on zenoh's transport_tls (rustls, ring with C and assembly,
# x509-parser, ...) and more of syn's features, so the first run rebuilds most of the
# dependency graph a second time in target/ (docs/reliability.md, Build cost); later runs
# rebuild this crate only.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --features tls --test security tls
