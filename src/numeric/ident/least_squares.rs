//! The least-squares step that both paths end with: (A, B, C, D) from the compressed
//! data W and the state map 𝒯 (NOTES.md's corrected step; notation of [`crate::numeric::ident`]).

use nalgebra::{DMatrix, DVector};

use super::IdentReport;
use crate::numeric::error::IdentError;
use crate::numeric::linalg::{JacobiReport, ensure_len, ensure_shape, jacobi_svd, mat_mul_into};
use crate::numeric::model::StateSpace;

/// Buffers of the least-squares step shared by the batch and the tracked paths.
#[derive(Debug, Default)]
pub(crate) struct LsWorkspace {
    /// Transposed right-hand side of the least squares, its rotations, singular values.
    rhs_t: DMatrix<f64>,
    v3: DMatrix<f64>,
    s3: DVector<f64>,
    lhs: DMatrix<f64>,
    y: DMatrix<f64>,
    x: DMatrix<f64>,
}

/// The least-squares step shared by both paths:
///
/// ```text
/// [ 𝒯 W[(m+l) : p+(m+l), :] ]   [A B] [ 𝒯 W[0:p, :]   ]
/// [ W[p+m : p+m+l, :]       ] = [C D] [ W[p : p+m, :] ]
/// ```
///
/// from W (rows 0..p+m+l are read) and 𝒯 (n × p), then (A, B, C, D) mapped back through the
/// channel scales into `model`. The solution only depends on the row space of 𝒯 up to an
/// invertible n × n factor (a change of state coordinates) and on W up to an orthogonal
/// factor on the right, which is what lets the tracked path feed it its own bases.
///
/// Returns the report of its Jacobi SVD.
///
/// # Errors
/// [`IdentError::Singular`] when the right-hand factor is numerically singular.
pub(crate) fn least_squares(
    ls: &mut LsWorkspace,
    w: &DMatrix<f64>,
    t: &DMatrix<f64>,
    (m, l, i, n): (usize, usize, usize, usize),
    scale: &[f64],
    model: &mut StateSpace,
    report: &mut IdentReport,
) -> Result<JacobiReport, IdentError> {
    let p = (m + l) * i;
    let r = w.ncols();
    ensure_shape(&mut ls.rhs_t, r, n + m);
    ensure_shape(&mut ls.lhs, n + l, r);
    for col in 0..r {
        for a in 0..n {
            let (mut past, mut shifted) = (0.0, 0.0);
            for k in 0..p {
                past += t[(a, k)] * w[(k, col)];
                shifted += t[(a, k)] * w[(m + l + k, col)];
            }
            ls.rhs_t[(col, a)] = past;
            ls.lhs[(a, col)] = shifted;
        }
        for c in 0..m {
            ls.rhs_t[(col, n + c)] = w[(p + c, col)];
        }
        for o in 0..l {
            ls.lhs[(n + o, col)] = w[(p + m + o, col)];
        }
    }
    ensure_shape(&mut ls.v3, n + m, n + m);
    ensure_len(&mut ls.s3, n + m);
    let svd = jacobi_svd(&mut ls.rhs_t, r, &mut ls.v3, &mut ls.s3);

    let (s_max, s_min) = (ls.s3[0], ls.s3[n + m - 1]);
    report.ls_condition = s_max / s_min;
    if s_min.is_nan() || s_min <= (r as f64) * f64::EPSILON * s_max {
        return Err(IdentError::Singular {
            condition: report.ls_condition,
        });
    }
    // RHSᵀ = G Σ⁻¹ · Σ V3ᵀ with G = rhs_t after rotation, so X = LHS G Σ⁻² V3ᵀ.
    ensure_shape(&mut ls.y, n + l, n + m);
    mat_mul_into(&mut ls.y, &ls.lhs, &ls.rhs_t);
    for c in 0..n + m {
        let inv = 1.0 / (ls.s3[c] * ls.s3[c]);
        ls.y.column_mut(c).scale_mut(inv);
    }
    ensure_shape(&mut ls.x, n + l, n + m);
    for row in 0..n + l {
        for col in 0..n + m {
            ls.x[(row, col)] = (0..n + m).map(|k| ls.y[(row, k)] * ls.v3[(col, k)]).sum();
        }
    }
    let x = &ls.x;
    write_model(|row, col| x[(row, col)], (m, l, n), scale, model);
    Ok(svd)
}

/// (A, B, C, D) from the solution X = [A B; C D] of the scaled data, mapped back through
/// the channel scales: B = X_B / s_u, C = s_y X_C, D = s_y X_D / s_u.
pub(crate) fn write_model(
    x: impl Fn(usize, usize) -> f64,
    (m, l, n): (usize, usize, usize),
    scale: &[f64],
    model: &mut StateSpace,
) {
    model.reshape(n, m, l);
    let (a_out, b_out, c_out, d_out) = model.parts_mut();
    for row in 0..n {
        for col in 0..n {
            a_out[(row, col)] = x(row, col);
        }
        for c in 0..m {
            b_out[(row, c)] = x(row, n + c) / scale[c];
        }
    }
    for o in 0..l {
        for col in 0..n {
            c_out[(o, col)] = scale[m + o] * x(n + o, col);
        }
        for c in 0..m {
            d_out[(o, c)] = scale[m + o] * x(n + o, n + c) / scale[c];
        }
    }
}
