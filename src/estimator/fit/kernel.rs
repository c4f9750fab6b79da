//! The hot kernel of the model-based fit: h_k(δ) and dh_k/dδ along one fault direction
//! by the recursion on P_k = A(δ)^(k−1) B(δ), in flat column-major buffers allocated
//! once (notation in [`super`]).

use crate::numeric::fault::{FaultDirection, FaultTarget};
use crate::numeric::model::StateSpace;

/// Flat column-major copies of the nominal model and the per-δ work of the hot path
/// (the products are 2×2-sized on the paper plant: plain loops beat matrix calls).
#[derive(Debug, Clone)]
pub(super) struct Flat {
    pub(super) n: usize,
    pub(super) m: usize,
    pub(super) l: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    /// E of each direction, flat.
    e: Vec<Vec<f64>>,
    a_d: Vec<f64>,
    b_d: Vec<f64>,
    c_d: Vec<f64>,
    p: Vec<f64>,
    dp: Vec<f64>,
    p_next: Vec<f64>,
    dp_next: Vec<f64>,
    h: Vec<f64>,
    dh: Vec<f64>,
}

impl Flat {
    /// Copies of the nominal model and of each direction's E, and zeroed work buffers.
    pub(super) fn new(nominal: &StateSpace, directions: &[FaultDirection]) -> Self {
        let (n, m, l) = (nominal.n_states(), nominal.n_inputs(), nominal.n_outputs());
        Self {
            n,
            m,
            l,
            a: nominal.a().as_slice().to_vec(),
            b: nominal.b().as_slice().to_vec(),
            c: nominal.c().as_slice().to_vec(),
            e: directions.iter().map(|d| d.e.as_slice().to_vec()).collect(),
            a_d: vec![0.0; n * n],
            b_d: vec![0.0; n * m],
            c_d: vec![0.0; l * n],
            p: vec![0.0; n * m],
            dp: vec![0.0; n * m],
            p_next: vec![0.0; n * m],
            dp_next: vec![0.0; n * m],
            h: vec![0.0; l * m],
            dh: vec![0.0; l * m],
        }
    }
}

/// h_k(δ) and dh_k/dδ for k = 1..=K along direction `d`, each passed to `per_k(k − 1,
/// h_k, dh_k)` (flat l × m, column-major). Recursion: P₁ = B(δ), dP₁ = E_B;
/// P_(k+1) = A(δ) P_k, dP_(k+1) = E_A P_k + A(δ) dP_k; h_k = C(δ) P_k,
/// dh_k = E_C P_k + C(δ) dP_k. Allocation-free.
#[inline(always)]
pub(super) fn recurse(
    f: &mut Flat,
    target: FaultTarget,
    d: usize,
    delta: f64,
    k_max: usize,
    mut per_k: impl FnMut(usize, &[f64], &[f64]),
) {
    let (n, m, l) = (f.n, f.m, f.l);
    let e = &f.e[d];
    f.a_d.copy_from_slice(&f.a);
    f.b_d.copy_from_slice(&f.b);
    f.c_d.copy_from_slice(&f.c);
    let faulty = match target {
        FaultTarget::A => &mut f.a_d,
        FaultTarget::B => &mut f.b_d,
        FaultTarget::C => &mut f.c_d,
    };
    for (x, &ex) in faulty.iter_mut().zip(e.iter()) {
        *x += delta * ex;
    }
    f.p.copy_from_slice(&f.b_d);
    match target {
        FaultTarget::B => f.dp.copy_from_slice(e),
        _ => f.dp.fill(0.0),
    }
    for k in 0..k_max {
        small_mul(&mut f.h, &f.c_d, &f.p, l, n, m);
        small_mul(&mut f.dh, &f.c_d, &f.dp, l, n, m);
        if target == FaultTarget::C {
            small_mul_add(&mut f.dh, e, &f.p, l, n, m);
        }
        per_k(k, &f.h, &f.dh);
        if k + 1 < k_max {
            small_mul(&mut f.p_next, &f.a_d, &f.p, n, n, m);
            small_mul(&mut f.dp_next, &f.a_d, &f.dp, n, n, m);
            if target == FaultTarget::A {
                small_mul_add(&mut f.dp_next, e, &f.p, n, n, m);
            }
            std::mem::swap(&mut f.p, &mut f.p_next);
            std::mem::swap(&mut f.dp, &mut f.dp_next);
        }
    }
}

/// out (r × c) ← x (r × k) y (k × c), column-major.
#[inline(always)]
fn small_mul(out: &mut [f64], x: &[f64], y: &[f64], r: usize, k: usize, c: usize) {
    for j in 0..c {
        for i in 0..r {
            let mut acc = 0.0;
            for t in 0..k {
                acc += x[t * r + i] * y[j * k + t];
            }
            out[j * r + i] = acc;
        }
    }
}

/// out (r × c) += x (r × k) y (k × c).
#[inline(always)]
fn small_mul_add(out: &mut [f64], x: &[f64], y: &[f64], r: usize, k: usize, c: usize) {
    for j in 0..c {
        for i in 0..r {
            let mut acc = 0.0;
            for t in 0..k {
                acc += x[t * r + i] * y[j * k + t];
            }
            out[j * r + i] += acc;
        }
    }
}
