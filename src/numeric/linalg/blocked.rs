//! Register-tiled matrix products for the tracked path at plant sizes (a Hankel of a
//! hundred rows and more, r of fifty and more), chosen at run time by [`super::kernels`]
//! above [`LARGE`] multiply–adds; below it (the paper's 16 × 10) the portable kernels stay,
//! bit for bit as before. Two instruction sets, one source (the macro `tiled!`): AVX-512
//! where the CPU has it (512-bit vectors, 32 registers: a 16 × 8 tile of C = A B in
//! sixteen accumulators, a 4 × 4 tile of Aᵀ B), else AVX2 with FMA (8 × 4 and 4 × 3).
//!
//! The kernels read column-major slices in place, with no packing and no buffer: at the
//! sizes of real plants (d ≤ 300) a panel of A's rows and a few columns of B stay in L1/L2,
//! so packing buys little. Allocating nothing per call is why they are written here rather
//! than taken from `matrixmultiply` or `gemm`, whose products allocate a packing buffer on
//! every call (docs/performance.md, *Plant sizes*, has the measurements and the comparison
//! with faer).

/// Multiply–adds (rows · inner · cols) from which a product takes the tiled kernels.
pub(crate) const LARGE: usize = 32 * 32 * 32;

/// Whether the CPU has the tiled kernels' instructions (AVX2 and FMA at least; cached by
/// std after the first call).
#[inline(always)]
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn wide() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}

/// C ← A B (`subtract`: C ← C − A B) with A `rows × inner`, B `inner × cols`; column j of
/// B is read from row `first(j)` on (non-decreasing in j; the rows above are zero).
///
/// # Safety
/// The CPU must support AVX2 and FMA ([`available`]).
#[cfg(target_arch = "x86_64")]
pub(crate) unsafe fn mat_mul(
    c: &mut [f64],
    a: &[f64],
    b: &[f64],
    shape: (usize, usize, usize),
    first: impl Fn(usize) -> usize,
    subtract: bool,
) {
    // SAFETY: the features are checked here (AVX-512) or by the caller (AVX2, FMA).
    unsafe {
        if wide() {
            avx512::mat_mul(c, a, b, shape, first, subtract)
        } else {
            avx2::mat_mul(c, a, b, shape, first, subtract)
        }
    }
}

/// C ← Aᵀ B with A `rows × ca`, B `rows × cb`, C `ca × cb`; `upper`: only the entries
/// with i ≤ j are needed (a symmetric product), whole tiles of the lower part are
/// skipped and the caller mirrors.
///
/// # Safety
/// As [`mat_mul`].
#[cfg(target_arch = "x86_64")]
pub(crate) unsafe fn mat_tmul(
    c: &mut [f64],
    a: &[f64],
    b: &[f64],
    shape: (usize, usize, usize),
    upper: bool,
) {
    // SAFETY: as in `mat_mul`.
    unsafe {
        if wide() {
            avx512::mat_tmul(c, a, b, shape, upper)
        } else {
            avx2::mat_tmul(c, a, b, shape, upper)
        }
    }
}

/// One instruction set's kernels: `$lanes` f64 per vector, tiles of `$v` vectors × `$w`
/// columns for A B and `$wa` × `$wb` dot products for Aᵀ B.
macro_rules! tiled {
    (
        $isa:ident, $feature:literal, $lanes:literal, ($v:literal, $w:literal),
        ($wa:literal, $wb:literal), $zero:ident, $load:ident, $storeu:ident, $set1:ident,
        $fma:ident, $sub:ident, $reduce:path
    ) => {
        #[cfg(target_arch = "x86_64")]
        mod $isa {
            use std::arch::x86_64::*;

            #[target_feature(enable = $feature)]
            pub(super) unsafe fn mat_mul(
                c: &mut [f64],
                a: &[f64],
                b: &[f64],
                (rows, inner, cols): (usize, usize, usize),
                first: impl Fn(usize) -> usize,
                subtract: bool,
            ) {
                assert!(
                    a.len() >= rows * inner && b.len() >= inner * cols && c.len() >= rows * cols
                );
                let mut product = Product {
                    c,
                    a,
                    b,
                    rows,
                    inner,
                    cols,
                    first,
                    subtract,
                };
                let mut i = 0;
                // SAFETY: i + lanes·V ≤ rows; the CPU has the features (the caller's
                // contract).
                unsafe {
                    while i + $lanes * $v <= rows {
                        product.rows_of::<$v>(i);
                        i += $lanes * $v;
                    }
                    while i + $lanes <= rows {
                        product.rows_of::<1>(i);
                        i += $lanes;
                    }
                }
                for i in i..rows {
                    for j in 0..cols {
                        let mut s = 0.0;
                        for k in (product.first)(j)..inner {
                            s = a[k * rows + i].mul_add(b[j * inner + k], s);
                        }
                        let out = &mut product.c[j * rows + i];
                        *out = if subtract { *out - s } else { s };
                    }
                }
            }

            /// The operands of [`mat_mul`].
            struct Product<'a, F> {
                c: &'a mut [f64],
                a: &'a [f64],
                b: &'a [f64],
                rows: usize,
                inner: usize,
                cols: usize,
                first: F,
                subtract: bool,
            }

            impl<F: Fn(usize) -> usize> Product<'_, F> {
                /// Rows i..i+lanes·V of C, column tile by column tile: the rows' panel
                /// of A stays in L1 while the columns of B pass.
                #[target_feature(enable = $feature)]
                unsafe fn rows_of<const V: usize>(&mut self, i: usize) {
                    let mut j = 0;
                    // SAFETY: j + W ≤ cols, i + lanes·V ≤ rows (the caller's).
                    unsafe {
                        while j + $w <= self.cols {
                            self.block::<V, $w>(i, j);
                            j += $w;
                        }
                        while j + 2 <= self.cols {
                            self.block::<V, 2>(i, j);
                            j += 2;
                        }
                        if j < self.cols {
                            self.block::<V, 1>(i, j);
                        }
                    }
                }

                /// C[i..i+lanes·V, j..j+W] in V·W accumulators: per k, V loads of A
                /// and W broadcasts of B feed V·W fused multiply–adds.
                #[target_feature(enable = $feature)]
                #[inline]
                unsafe fn block<const V: usize, const W: usize>(&mut self, i: usize, j: usize) {
                    let (rows, inner) = (self.rows, self.inner);
                    let (ap, bp) = (self.a.as_ptr(), self.b.as_ptr());
                    // SAFETY: i + lanes·V ≤ rows, j + W ≤ cols, k < inner: inside the
                    // asserted slices.
                    unsafe {
                        let mut acc = [[$zero(); V]; W];
                        for k in (self.first)(j)..inner {
                            let mut av = [$zero(); V];
                            for (v, av) in av.iter_mut().enumerate() {
                                *av = $load(ap.add(k * rows + i + $lanes * v));
                            }
                            for (jj, acc) in acc.iter_mut().enumerate() {
                                let bb = $set1(*bp.add((j + jj) * inner + k));
                                for v in 0..V {
                                    acc[v] = $fma(av[v], bb, acc[v]);
                                }
                            }
                        }
                        let cp = self.c.as_mut_ptr();
                        for (jj, acc) in acc.iter().enumerate() {
                            for (v, &value) in acc.iter().enumerate() {
                                let out = cp.add((j + jj) * rows + i + $lanes * v);
                                let value = if self.subtract {
                                    $sub($load(out), value)
                                } else {
                                    value
                                };
                                $storeu(out, value);
                            }
                        }
                    }
                }
            }

            #[target_feature(enable = $feature)]
            pub(super) unsafe fn mat_tmul(
                c: &mut [f64],
                a: &[f64],
                b: &[f64],
                (rows, ca, cb): (usize, usize, usize),
                upper: bool,
            ) {
                assert!(a.len() >= rows * ca && b.len() >= rows * cb && c.len() >= ca * cb);
                let mut j = 0;
                while j < cb {
                    let wb = (cb - j).min($wb);
                    let mut i = 0;
                    while i < ca && !(upper && i > j + wb - 1) {
                        let wa = (ca - i).min($wa);
                        let at = Dots {
                            c: &mut *c,
                            a,
                            b,
                            rows,
                            ca,
                            i,
                            j,
                        };
                        // SAFETY: i + wa ≤ ca, j + wb ≤ cb; the CPU has the features.
                        unsafe {
                            match (wa == $wa, wb == $wb) {
                                (true, true) => at.tile::<$wa, $wb>(),
                                (true, false) => at.narrow::<$wa>(wb),
                                (false, _) => at.narrow::<1>(wb),
                            }
                        }
                        i += if wa == $wa { $wa } else { 1 };
                    }
                    j += wb;
                }
            }

            /// Dot products a_(i+ii)ᵀ b_(j+jj) into C.
            struct Dots<'a> {
                c: &'a mut [f64],
                a: &'a [f64],
                b: &'a [f64],
                rows: usize,
                ca: usize,
                i: usize,
                j: usize,
            }

            impl Dots<'_> {
                /// WA × (wb ≤ the full width) dot products, one column of B at a time.
                #[target_feature(enable = $feature)]
                unsafe fn narrow<const WA: usize>(mut self, wb: usize) {
                    for _ in 0..wb {
                        // SAFETY: as in `tile`.
                        unsafe { self.tile_at::<WA, 1>() };
                        self.j += 1;
                    }
                }

                #[target_feature(enable = $feature)]
                unsafe fn tile<const WA: usize, const WB: usize>(mut self) {
                    // SAFETY: the caller's bounds.
                    unsafe { self.tile_at::<WA, WB>() }
                }

                /// The WA × WB dot products in WA·WB accumulators.
                #[target_feature(enable = $feature)]
                #[inline]
                unsafe fn tile_at<const WA: usize, const WB: usize>(&mut self) {
                    let (rows, i, j) = (self.rows, self.i, self.j);
                    let (ap, bp) = (self.a.as_ptr(), self.b.as_ptr());
                    let full = rows - rows % $lanes;
                    let mut sums = [[0.0f64; WB]; WA];
                    // SAFETY: t + lanes ≤ full ≤ rows, i + WA ≤ ca, j + WB ≤ cb.
                    unsafe {
                        let mut acc = [[$zero(); WB]; WA];
                        let mut t = 0;
                        while t < full {
                            let mut av = [$zero(); WA];
                            for (ii, av) in av.iter_mut().enumerate() {
                                *av = $load(ap.add((i + ii) * rows + t));
                            }
                            for jj in 0..WB {
                                let bv = $load(bp.add((j + jj) * rows + t));
                                for ii in 0..WA {
                                    acc[ii][jj] = $fma(av[ii], bv, acc[ii][jj]);
                                }
                            }
                            t += $lanes;
                        }
                        for ii in 0..WA {
                            for jj in 0..WB {
                                sums[ii][jj] = $reduce(acc[ii][jj]);
                            }
                        }
                    }
                    for ii in 0..WA {
                        for jj in 0..WB {
                            let (x, y) = (&self.a[(i + ii) * rows..], &self.b[(j + jj) * rows..]);
                            let mut s = sums[ii][jj];
                            for t in full..rows {
                                s = x[t].mul_add(y[t], s);
                            }
                            self.c[(j + jj) * self.ca + i + ii] = s;
                        }
                    }
                }
            }
        }
    };
}

tiled!(
    avx2,
    "avx2,fma",
    4,
    (2, 4),
    (4, 3),
    _mm256_setzero_pd,
    _mm256_loadu_pd,
    _mm256_storeu_pd,
    _mm256_set1_pd,
    _mm256_fmadd_pd,
    _mm256_sub_pd,
    super::sum256
);
tiled!(
    avx512,
    "avx512f",
    8,
    (2, 8),
    (4, 4),
    _mm512_setzero_pd,
    _mm512_loadu_pd,
    _mm512_storeu_pd,
    _mm512_set1_pd,
    _mm512_fmadd_pd,
    _mm512_sub_pd,
    _mm512_reduce_add_pd
);

/// The sum of a 256-bit vector's four values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn sum256(v: std::arch::x86_64::__m256d) -> f64 {
    use std::arch::x86_64::*;
    let pair = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
    _mm_cvtsd_f64(_mm_add_pd(pair, _mm_unpackhi_pd(pair, pair)))
}

/// Columns per block of [`orthonormalize`].
pub(crate) const BLOCK: usize = 8;

/// Scratch values [`orthonormalize`] needs for `cols` columns.
pub const fn orthonormalize_scratch(cols: usize) -> usize {
    cols * BLOCK + 2 * BLOCK
}

/// The norms of the first `width` columns of `block` into `out`.
fn column_norms(block: &[f64], rows: usize, width: usize, out: &mut [f64]) {
    for (k, norm) in out.iter_mut().enumerate().take(width) {
        let col = &block[k * rows..(k + 1) * rows];
        *norm = super::kernels::dot_fast(col, col).sqrt();
    }
}

/// Block classical Gram–Schmidt with selective reorthogonalisation: for each block of
/// [`BLOCK`] columns, C = Q_doneᵀ Z_blk and Z_blk ← Z_blk − Q_done C (the tiled products,
/// which carry nearly all of the rows·cols² multiply–adds), a second such pass unless every
/// column of the block kept more than 1/√2 of its norm, then the block's own
/// columns by [`super::kernels::project_out`]. The same column order and nested spaces as
/// the column-by-column [`super::kernels::orthonormalize`]; false when a column keeps no
/// more than `1e-10` of its norm (numerically rank deficient).
///
/// # Safety
/// As [`mat_mul`]; `c` holds [`orthonormalize_scratch`]`(cols)` values.
#[cfg(target_arch = "x86_64")]
pub(crate) unsafe fn orthonormalize(
    q: &mut [f64],
    z: &[f64],
    rows: usize,
    cols: usize,
    c: &mut [f64],
) -> bool {
    q[..rows * cols].copy_from_slice(&z[..rows * cols]);
    let (coef, norms) = c.split_at_mut(cols * BLOCK);
    let mut k0 = 0;
    while k0 < cols {
        let width = BLOCK.min(cols - k0);
        let (done, rest) = q.split_at_mut(k0 * rows);
        let block = &mut rest[..width * rows];
        if k0 > 0 {
            let (before, after) = norms.split_at_mut(BLOCK);
            column_norms(block, rows, width, before);
            let coef = &mut coef[..k0 * width];
            for pass in 0..2 {
                // SAFETY: the caller checked the CPU; the shapes are those of the slices.
                unsafe {
                    mat_tmul(coef, done, block, (rows, k0, width), false);
                    mat_mul(block, done, coef, (rows, k0, width), |_| 0, true);
                }
                column_norms(block, rows, width, after);
                let kept = |k: usize| after[k] > super::kernels::REORTHOGONALIZE_BELOW * before[k];
                if pass == 0 && (0..width).all(kept) {
                    // Every column kept more than 1/√2 of its norm: orthogonal to the
                    // done ones to working precision already (as column by column).
                    break;
                }
            }
            for kk in 0..width {
                let (norm, left) = (before[kk], after[kk]);
                if !(norm > 0.0 && norm.is_finite() && left > 1e-10 * norm) {
                    return false;
                }
            }
        }
        for kk in 0..width {
            let (before, col) = block.split_at_mut(kk * rows);
            if !super::kernels::project_out(&mut col[..rows], before, rows, kk, coef) {
                return false;
            }
        }
        k0 += width;
    }
    true
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::numeric::linalg::tests::pseudo_random;
    use nalgebra::DMatrix;

    type MatMul =
        unsafe fn(&mut [f64], &[f64], &[f64], (usize, usize, usize), fn(usize) -> usize, bool);
    type MatTmul = unsafe fn(&mut [f64], &[f64], &[f64], (usize, usize, usize), bool);

    /// Both instruction sets' kernels this CPU can run.
    fn kernels() -> Vec<(&'static str, MatMul, MatTmul)> {
        let mut all: Vec<(&'static str, MatMul, MatTmul)> = Vec::new();
        if available() {
            all.push(("avx2", avx2::mat_mul, avx2::mat_tmul));
        }
        if available() && wide() {
            all.push(("avx512", avx512::mat_mul, avx512::mat_tmul));
        }
        all
    }

    #[test]
    fn tiled_products_match_nalgebra_for_every_remainder() {
        if kernels().is_empty() {
            eprintln!("no AVX2/FMA on this CPU: the tiled kernels are not used here");
        }
        for (isa, mul, tmul) in kernels() {
            for (rows, inner, cols) in [(37, 33, 35), (168, 168, 91), (40, 41, 6), (9, 70, 1)] {
                let a = pseudo_random(rows, inner, 3 + rows as u64);
                let b = pseudo_random(inner, cols, 4 + cols as u64);
                let want = &a * &b;
                let mut c = vec![0.0; rows * cols];
                let shape = (rows, inner, cols);
                unsafe { mul(&mut c, a.as_slice(), b.as_slice(), shape, |_| 0, false) };
                let scale = want.amax();
                let got = DMatrix::from_vec(rows, cols, c.clone());
                assert!((got - &want).amax() < 1e-13 * scale, "{isa} {shape:?}");
                unsafe { mul(&mut c, a.as_slice(), b.as_slice(), shape, |_| 0, true) };
                assert!(
                    DMatrix::from_vec(rows, cols, c).amax() < 1e-13 * scale,
                    "{isa}"
                );
                // A lower-triangular right factor, read from the diagonal down.
                let l = pseudo_random(inner, inner, 6).lower_triangle();
                let mut c = vec![0.0; rows * inner];
                unsafe {
                    mul(
                        &mut c,
                        a.as_slice(),
                        l.as_slice(),
                        (rows, inner, inner),
                        |j| j,
                        false,
                    )
                };
                let want_l = &a * &l;
                let err = (DMatrix::from_vec(rows, inner, c) - &want_l).amax();
                assert!(err < 1e-13 * want_l.amax(), "{isa} lower");
                let d = pseudo_random(rows, cols, 5);
                let want = a.transpose() * &d;
                let mut e = vec![f64::NAN; inner * cols];
                unsafe {
                    tmul(
                        &mut e,
                        a.as_slice(),
                        d.as_slice(),
                        (rows, inner, cols),
                        false,
                    )
                };
                let err = (DMatrix::from_vec(inner, cols, e) - &want).amax();
                assert!(err < 1e-13 * want.amax(), "{isa} tmul {shape:?}");
                let want = a.transpose() * &a;
                let mut g = vec![f64::NAN; inner * inner];
                unsafe {
                    tmul(
                        &mut g,
                        a.as_slice(),
                        a.as_slice(),
                        (rows, inner, inner),
                        true,
                    )
                };
                for j in 0..inner {
                    for i in 0..=j {
                        let err = (g[j * inner + i] - want[(i, j)]).abs();
                        assert!(err < 1e-13 * want.amax(), "{isa} ({i}, {j})");
                    }
                }
            }
        }
    }

    #[test]
    fn block_gram_schmidt_is_orthonormal_nested_and_refuses_dependence() {
        if !available() {
            return;
        }
        for (rows, cols) in [(168, 91), (41, 37)] {
            let z = pseudo_random(rows, cols, 33);
            let mut q = vec![0.0; rows * cols];
            let mut c = vec![0.0; orthonormalize_scratch(cols)];
            assert!(unsafe { orthonormalize(&mut q, z.as_slice(), rows, cols, &mut c) });
            let qm = DMatrix::from_vec(rows, cols, q.clone());
            assert!((qm.transpose() * &qm - DMatrix::identity(cols, cols)).amax() < 1e-14);
            // Z = Q R with R upper triangular: the column spaces are nested.
            let r = qm.transpose() * &z;
            for j in 0..cols {
                for i in (j + 1)..cols {
                    assert!(r[(i, j)].abs() < 1e-13, "({i}, {j})");
                }
            }
            // A column that repeats one of an earlier block (and one inside its own block)
            // is refused.
            for (from, to) in [(2, BLOCK + 3), (BLOCK + 1, BLOCK + 4)] {
                let mut dup = z.as_slice().to_vec();
                let copy: Vec<f64> = dup[from * rows..(from + 1) * rows].to_vec();
                dup[to * rows..(to + 1) * rows].copy_from_slice(&copy);
                assert!(!unsafe { orthonormalize(&mut q, &dup, rows, cols, &mut c) });
            }
        }
    }
}
