#!/usr/bin/env bash
# What faer would bring to the identification's linear algebra (docs/performance.md,
# *Plant sizes*): its release build time from cold, and on this machine the time of a
# full symmetric eigen-decomposition of G = H Hᵀ, of the SVD of H with all of U, and the
# rate of the product G Q, at the commissioned DaISy windows' sizes (d × j = 168 × 400,
# evaporator; 252 × 150, glassfurnace; r = 91). Builds a scratch crate outside the
# repository (faer alone, as markov-fdi's batch path uses it since it depends on it);
# needs crates.io.
#
#     bash scripts/weigh_faer.sh            # ~8 min on a 2-core VM, most of it the build
set -euo pipefail
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
mkdir -p "$dir/src"
cat > "$dir/Cargo.toml" <<'TOML'
[package]
name = "weigh-faer"
version = "0.1.0"
edition = "2024"
[dependencies]
faer = { version = "=0.24.4", default-features = false, features = ["std", "linalg"] }
TOML
cat > "$dir/src/main.rs" <<'RUST'
use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::evd::{ComputeEigenvectors, SelfAdjointEvdParams, self_adjoint_evd, self_adjoint_evd_scratch};
use faer::linalg::svd::{ComputeSvdVectors, SvdParams, svd, svd_scratch};
use faer::{Accum, Mat, Par, Spec};
use std::time::Instant;

fn main() {
    let mut seed = 1u64;
    let mut next = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    for (d, j, r) in [(168usize, 400usize, 91usize), (252, 150, 91)] {
        let h = Mat::from_fn(d, j, |_, _| next());
        let g = &h * h.transpose();
        let reps = 100;
        let ep: Spec<SelfAdjointEvdParams, f64> = Default::default();
        let mut buf = MemBuffer::new(self_adjoint_evd_scratch::<f64>(d, ComputeEigenvectors::Yes, Par::Seq, ep));
        let (mut s, mut u) = (Diag::<f64>::zeros(d), Mat::<f64>::zeros(d, d));
        let t = Instant::now();
        for _ in 0..reps {
            self_adjoint_evd(g.as_ref(), s.as_mut(), Some(u.as_mut()), Par::Seq, MemStack::new(&mut buf), ep).unwrap();
        }
        let evd = t.elapsed().as_secs_f64() / reps as f64 * 1e3;
        let sp: Spec<SvdParams, f64> = Default::default();
        let mut buf = MemBuffer::new(svd_scratch::<f64>(d, j, ComputeSvdVectors::Full, ComputeSvdVectors::No, Par::Seq, sp));
        let mut sv = Diag::<f64>::zeros(d.min(j));
        let t = Instant::now();
        for _ in 0..reps {
            svd(h.as_ref(), sv.as_mut(), Some(u.as_mut()), None, Par::Seq, MemStack::new(&mut buf), sp).unwrap();
        }
        let svd_ms = t.elapsed().as_secs_f64() / reps as f64 * 1e3;
        let q = Mat::from_fn(d, r, |_, _| next());
        let mut y = Mat::<f64>::zeros(d, r);
        let reps = 2000;
        let t = Instant::now();
        for _ in 0..reps {
            faer::linalg::matmul::matmul(y.as_mut(), Accum::Replace, g.as_ref(), q.as_ref(), 1.0, Par::Seq);
        }
        let mm = t.elapsed().as_secs_f64() / reps as f64;
        println!(
            "d = {d}, j = {j}: symmetric EVD of G (all vectors) {evd:.2} ms; SVD of H (all of U) {svd_ms:.2} ms; G Q (r = {r}) {:.1} µs = {:.1} GFLOP/s",
            mm * 1e6,
            2.0 * (d * d * r) as f64 / mm / 1e9
        );
    }
}
RUST
cd "$dir"
start=$(date +%s)
cargo build --release --quiet
echo "faer 0.24.4 release build: $(( $(date +%s) - start )) s wall (CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-fresh})"
"${CARGO_TARGET_DIR:-target}/release/weigh-faer"
