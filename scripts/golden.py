#!/usr/bin/env python3
"""Independent NumPy reference for markov-fdi: writes the golden files the Rust tests use.

What it computes
----------------
The deterministic SVD-intersection subspace identification of Moonen et al. as used in
the paper (eqs. 2-13), in the consistent "reference form" of /work/shared/paper/NOTES.md
("Eq. 11, the least-squares step, written out"):

  * block Hankel H (2p x j, p = (m+l)i, j = T-2i+1); block row b holds [u(t+b); y(t+b)]
    (the m inputs first, then the l outputs) for columns t = 0..j-1;
  * H = U S V^T (full U); r = 2mi+n; U11 = U[0:p,0:r], U12 = U[0:p,r:2p], S11 = diag(s[:r]);
  * Uq = first n left singular vectors of U12^T U11 S11; T = Uq^T U12^T (n x p);
  * W = U[:, :r] S11; solve, in the least-squares sense,
        [T W[m+l : p+m+l]; W[p+m : p+m+l]] = [[A, B], [C, D]] [T W[0:p]; W[p : p+m]];
  * Markov parameters h0 = D, hk = C A^(k-1) B (k = 1..20);
  * consistency = s[r]/s[0]; intersection singular values = svd(U12^T U11 S11).

It writes (paths relative to the repo root)
  tests/data/golden_ident.json  - identification cases:
      a) "paper_eq18": the paper's benchmark (eq. 17) driven by the 23 inputs of eq. 18;
      b) "random_mimo_<k>": 8 random stable noise-free MIMO systems (seeded);
      c) "paper_noisy": the benchmark with uniform input and white output noise (seeded).
  tests/data/paper_eq18.dat     - case a) as a plain data file (the README's quick start);
  tests/data/table2.json        - TABLE II rows 1-49 (as printed) next to the exact
      h1..h5 of A + delta*E, E = [[1, 1], [0, 0]] (the fault direction; see NOTES.md).

Only the SVD-invariant quantities are stored (singular values, Markov parameters,
eigenvalues), so the golden values do not depend on the sign/basis choices of any SVD.
The numpy and python versions and every seed are recorded inside the JSON files.

How to run
----------
From the repository root:    python3 scripts/golden.py
(needs numpy only: `pip install numpy`). The script asserts its own checks and prints
the check figures; it exits non-zero if a check fails.
"""

import json
import os
import platform
import sys

import numpy as np

N_MARKOV = 21  # h0 .. h20

# ---------------------------------------------------------------------------------------
# The paper's benchmark system (eq. 17) and data (eqs. 18, 19)
# ---------------------------------------------------------------------------------------
A_PAPER = np.array([[-0.2, 0.3], [1.0, 0.0]])
B_PAPER = np.array([[1.0], [0.0]])
C_PAPER = np.array([[1.0, -1.0]])
D_PAPER = np.array([[0.0]])

# Eq. 18 inputs, four decimals (MATLAB classic `rand`, state 0), see NOTES.md.
U_EQ18 = [0.9501, 0.2311, 0.6068, 0.4860, 0.8913, 0.7621, 0.4565, 0.0185, 0.8214, 0.4447,
          0.6154, 0.7919, 0.9218, 0.7382, 0.1763, 0.4057, 0.9355, 0.9169, 0.4103, 0.8936,
          0.0579, 0.3529, 0.8132]
# Eq. 19 outputs exactly as printed (two decimals).
Y_EQ19 = [0.00, 0.95, -0.91, 0.84, -0.56, 0.77, -0.45, 0.02, -0.58, 0.92, -0.73, 0.59,
          -0.16, 0.34, -0.30, -0.40, 0.22, 0.37, -0.03, -0.39, 0.55, -1.06, 0.67]

# TABLE II of the paper, rows 1-49 as printed: (Inp1, Inp2, Inp3, Inp4, Inp5, tar1).
TABLE2_PAPER = [
    (1.00, 1.00, 0.75, -0.38, 0.19, -0.3),  # 1
    (1.00, 1.00, 0.66, -0.40, 0.23, -0.2),  # 2
    (1.00, 1.00, 0.59, -0.44, 0.25, -0.1),  # 3
    (1.00, 1.00, 0.54, -0.47, 0.26, 0),  # 4
    (1.00, 1.00, 0.51, -0.49, 0.25, 0.1),  # 5
    (1.00, 1.00, 0.50, -0.50, 0.25, 0.2),  # 6
    (1.00, 1.00, 0.51, -0.49, 0.26, 0.3),  # 7
    (1.00, 1.00, 0.54, -0.45, 0.29, 0.4),  # 8
    (1.00, 1.00, 0.59, -0.38, 0.36, 0.5),  # 9
    (1.00, 1.00, 0.66, -0.28, 0.48, 0.6),  # 10
    (1.00, 1.00, 0.75, -0.13, 0.69, 0.7),  # 11
    (1.00, 1.00, 0.86, 0.08, 0.99, 0.8),  # 12
    (1.00, 1.00, 0.99, 0.33, 1.42, 0.9),  # 13
    (1.00, 1.00, 1.14, 0.65, 2.00, 1),  # 14
    (1.00, 1.00, 1.31, 1.04, 2.77, 1.1),  # 15
    (1.00, 1.00, 1.50, 1.50, 3.75, 1.2),  # 16
    (1.00, 1.00, 1.71, 2.04, 4.98, 1.3),  # 17
    (1.00, 1.00, 1.94, 2.67, 6.50, 1.4),  # 18
    (1.00, 1.00, 2.19, 3.39, 8.35, 1.5),  # 19
    (1.00, 1.00, 2.46, 4.20, 10.56, 1.6),  # 20
    (1.00, 1.00, 2.75, 5.13, 13.19, 1.7),  # 21
    (1.00, 1.00, 3.06, 6.16, 16.28, 1.8),  # 22
    (1.00, 1.00, 3.39, 7.30, 19.87, 1.9),  # 23
    (1.00, 1.00, 3.74, 8.57, 24.03, 2),  # 24
    (1.00, 1.00, 4.11, 9.97, 28.81, 2.1),  # 25
    (1.00, 1.00, 4.50, 11.50, 34.25, 2.2),  # 26
    (1.00, 1.00, 4.91, 13.17, 40.43, 2.3),  # 27
    (1.00, 1.00, 5.34, 14.99, 47.39, 2.4),  # 28
    (1.00, 1.00, 5.79, 16.96, 55.21, 2.5),  # 29
    (1.00, 1.00, 6.26, 19.08, 63.96, 2.6),  # 30
    (1.00, 1.00, 6.75, 21.38, 73.69, 2.7),  # 31
    (1.00, 1.00, 7.26, 23.84, 84.48, 2.8),  # 32
    (1.00, 1.00, 7.79, 26.47, 96.41, 2.9),  # 33
    (1.00, 1.00, 8.34, 29.29, 109.54, 3),  # 34
    (1.00, 1.00, 8.91, 32.30, 123.96, 3.1),  # 35
    (1.00, 1.00, 9.50, 35.50, 139.75, 3.2),  # 36
    (1.00, 1.00, 10.11, 38.90, 156.99, 3.3),  # 37
    (1.00, 1.00, 10.74, 42.51, 175.77, 3.4),  # 38
    (1.00, 1.00, 11.39, 46.33, 196.14, 3.5),  # 39
    (1.00, 1.00, 12.06, 50.36, 218.26, 3.6),  # 40
    (1.00, 1.00, 12.75, 54.63, 242.20, 3.7),  # 41
    (1.00, 1.00, 13.46, 59.12, 268.04, 3.8),  # 42
    (1.00, 1.00, 14.19, 63.86, 295.83, 3.9),  # 43
    (1.00, 1.00, 14.94, 68.80, 325.72, 4),  # 44
    (1.00, 1.00, 15.71, 74.00, 357.90, 4.1),  # 45
    (1.00, 1.00, 16.52, 79.50, 392.44, 4.2),  # 46
    (1.00, 1.00, 17.35, 85.12, 429.03, 4.3),  # 47
    (1.00, 1.00, 18.15, 91.25, 475.70, 4.4),  # 48
    (1.00, 1.00, 19.00, 97.17, 510.49, 4.5),  # 49
]
E_FAULT = np.array([[1.0, 1.0], [0.0, 0.0]])  # fault direction: delta on A's first row

# Random MIMO cases: (m, l, n, i, seed). All satisfy l*i > n.
RANDOM_CASES = [
    (1, 1, 3, 4, 101),
    (2, 1, 2, 3, 102),
    (1, 2, 4, 3, 103),
    (2, 2, 3, 3, 104),
    (3, 2, 5, 4, 105),
    (2, 3, 4, 2, 106),
    (3, 3, 6, 3, 107),
    (1, 3, 2, 2, 108),
]
NOISY_SEED = 2024
NOISY_SIGMA = 0.01


# ---------------------------------------------------------------------------------------
# Simulation and the identification algorithm
# ---------------------------------------------------------------------------------------
def simulate(a, b, c, d, u):
    """x(t+1) = A x(t) + B u(t), y(t) = C x(t) + D u(t), x(0) = 0. u: (T, m) -> y: (T, l)."""
    x = np.zeros(a.shape[0])
    y = np.empty((u.shape[0], c.shape[0]))
    for t in range(u.shape[0]):
        y[t] = c @ x + d @ u[t]
        x = a @ x + b @ u[t]
    return y


def markov(a, b, c, d, count=N_MARKOV):
    """[h0, ..., h_{count-1}] with h0 = D, hk = C A^(k-1) B."""
    hs = [d.copy()]
    ak_b = b.copy()
    for _ in range(1, count):
        hs.append(c @ ak_b)
        ak_b = a @ ak_b
    return hs


def block_hankel(u, y, i):
    """2p x j block Hankel; block row b, column t = [u(t+b); y(t+b)]."""
    T, m = u.shape
    l = y.shape[1]
    j = T - 2 * i + 1
    assert j >= 1, "not enough samples"
    z = np.hstack([u, y])  # (T, m+l): sample t -> [u(t); y(t)]
    h = np.empty((2 * i * (m + l), j))
    for b in range(2 * i):
        h[b * (m + l):(b + 1) * (m + l), :] = z[b:b + j, :].T
    return h


def identify(u, y, n, i):
    """SVD-intersection identification (reference form). Returns a dict."""
    m, l = u.shape[1], y.shape[1]
    p = (m + l) * i
    r = 2 * m * i + n
    h = block_hankel(u, y, i)
    U, s, _vt = np.linalg.svd(h, full_matrices=True)  # U: 2p x 2p
    assert r < 2 * p, "need 2li > n"
    s_full = np.zeros(2 * p)
    s_full[:len(s)] = s  # if j < 2p the trailing singular values are exactly zero
    u11 = U[0:p, 0:r]
    u12 = U[0:p, r:2 * p]
    s11 = np.diag(s_full[0:r])
    inter = u12.T @ u11 @ s11  # (2p-r) x r
    uq_all, sq, _ = np.linalg.svd(inter, full_matrices=True)
    uq = uq_all[:, 0:n]
    tmat = uq.T @ u12.T  # n x p : past block rows -> state x(t+i)
    w = U[:, 0:r] @ s11  # = H V[:, :r], the compressed data
    lhs = np.vstack([tmat @ w[(m + l):p + (m + l), :], w[p + m:p + m + l, :]])  # (n+l) x r
    rhs = np.vstack([tmat @ w[0:p, :], w[p:p + m, :]])  # (n+m) x r
    # [[A, B], [C, D]] RHS = LHS  <=>  RHS^T Theta^T = LHS^T (least squares)
    theta_t, *_ = np.linalg.lstsq(rhs.T, lhs.T, rcond=None)
    theta = theta_t.T
    a, b = theta[0:n, 0:n], theta[0:n, n:n + m]
    c, d = theta[n:n + l, 0:n], theta[n:n + l, n:n + m]
    return {
        "a": a, "b": b, "c": c, "d": d,
        "singular_values": s_full,
        "intersection_singular_values": sq,
        "consistency": s_full[r] / s_full[0],
    }


def sorted_eigs(a):
    """Eigenvalues as [re, im], sorted by re descending, then im descending."""
    ev = np.linalg.eigvals(a)
    pairs = sorted(((float(z.real), float(z.imag)) for z in ev), key=lambda q: (-q[0], -q[1]))
    return [[re, im] for re, im in pairs]


def random_stable_a(rng, n):
    """Q blkdiag(...) Q^T, Q random orthogonal; eigenvalue moduli uniform in [0.2, 0.9]."""
    n_pairs = int(rng.integers(0, n // 2 + 1))
    blocks = []
    for _ in range(n_pairs):
        rho, theta = rng.uniform(0.2, 0.9), rng.uniform(0.1, np.pi - 0.1)
        blocks.append(rho * np.array([[np.cos(theta), -np.sin(theta)],
                                      [np.sin(theta), np.cos(theta)]]))
    for _ in range(n - 2 * n_pairs):
        blocks.append(np.array([[rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.9)]]))
    blk = np.zeros((n, n))
    k = 0
    for bl in blocks:
        q = bl.shape[0]
        blk[k:k + q, k:k + q] = bl
        k += q
    q_mat, r_mat = np.linalg.qr(rng.standard_normal((n, n)))
    q_mat = q_mat * np.sign(np.diag(r_mat))  # Haar-distributed orthogonal matrix
    return q_mat @ blk @ q_mat.T


# ---------------------------------------------------------------------------------------
# JSON helpers
# ---------------------------------------------------------------------------------------
def mat(x):
    return [[float(v) for v in row] for row in np.atleast_2d(x)]


def vec(x):
    return [float(v) for v in np.ravel(x)]


def max_markov_err(h_id, h_true):
    scale = max(np.max(np.abs(h)) for h in h_true)
    err = max(np.max(np.abs(p - q)) for p, q in zip(h_id, h_true))
    return err, scale


def make_case(name, u, y, n, i, sys_true=None, extra=None):
    res = identify(u, y, n, i)
    h_id = markov(res["a"], res["b"], res["c"], res["d"])
    case = {
        "name": name,
        "m": int(u.shape[1]), "l": int(y.shape[1]), "n": int(n), "block_rows": int(i),
        "u": mat(u), "y": mat(y),
    }
    if extra:
        case.update(extra)
    if sys_true is not None:
        case["true"] = {k: mat(v) for k, v in zip("abcd", sys_true)}
    case["singular_values"] = vec(res["singular_values"])
    case["intersection_singular_values"] = vec(res["intersection_singular_values"])
    case["consistency"] = float(res["consistency"])
    case["markov_identified"] = [mat(h) for h in h_id]
    if sys_true is not None:
        case["markov_true"] = [mat(h) for h in markov(*sys_true)]
    case["eigenvalues_identified"] = sorted_eigs(res["a"])
    return case, res, h_id


# ---------------------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------------------
def main():
    root = os.getcwd()
    out_dir = os.path.join(root, "tests", "data")
    if not os.path.isdir(os.path.join(root, "src")):
        sys.exit("run from the repository root: python3 scripts/golden.py")
    os.makedirs(out_dir, exist_ok=True)
    versions = {"python": platform.python_version(), "numpy": np.__version__}
    cases = []
    paper_sys = (A_PAPER, B_PAPER, C_PAPER, D_PAPER)

    # a) paper benchmark, eq. 18 inputs -------------------------------------------------
    u = np.array(U_EQ18).reshape(-1, 1)
    y = simulate(*paper_sys, u)
    y_err = np.max(np.abs(y[:, 0] - np.array(Y_EQ19)))
    print(f"[paper_eq18] max |y_sim - y_eq19| = {y_err:.3e}  (limit 0.005)")
    assert y_err <= 0.005, "simulated outputs do not reproduce eq. 19"
    case, res, h_id = make_case("paper_eq18", u, y, 2, 4, paper_sys)
    case["y_paper_eq19"] = list(Y_EQ19)
    eig = case["eigenvalues_identified"]
    print(f"[paper_eq18] eigenvalues = {eig[0][0]:.6f}{eig[0][1]:+.1e}i, "
          f"{eig[1][0]:.6f}{eig[1][1]:+.1e}i")
    assert abs(eig[0][0] - 0.456776) < 1e-6 and abs(eig[1][0] + 0.656776) < 1e-6
    assert abs(eig[0][1]) < 1e-12 and abs(eig[1][1]) < 1e-12
    err, scale = max_markov_err(h_id, markov(*paper_sys))
    print(f"[paper_eq18] max Markov error h0..h20 = {err:.3e}; consistency s[r]/s[0] = "
          f"{case['consistency']:.3e}; H is {len(case['singular_values'])} x {u.shape[0] - 7}")
    assert err < 1e-12
    cases.append(case)

    # b) random noise-free MIMO --------------------------------------------------------
    for k, (m, l, n, i, seed) in enumerate(RANDOM_CASES):
        assert l * i > n
        rng = np.random.default_rng(seed)
        a = random_stable_a(rng, n)
        b = rng.standard_normal((n, m))
        c = rng.standard_normal((l, n))
        d = rng.standard_normal((l, m))
        j = 2 * (m + l) * i + 10
        T = j + 2 * i - 1
        u = rng.standard_normal((T, m))
        y = simulate(a, b, c, d, u)
        case, res, h_id = make_case(f"random_mimo_{k + 1}", u, y, n, i, (a, b, c, d),
                                    extra={"seed": seed})
        err, scale = max_markov_err(h_id, markov(a, b, c, d))
        rho = max(abs(np.linalg.eigvals(a)))
        print(f"[random_mimo_{k + 1}] (m,l,n,i)=({m},{l},{n},{i}) seed={seed} T={T} "
              f"rho(A)={rho:.3f}: rel Markov err = {err / scale:.3e}, "
              f"consistency = {case['consistency']:.3e}")
        assert err <= 1e-9 * scale, "identified Markov parameters do not match the truth"
        ev_true = sorted_eigs(a)
        ev_err = max(abs(complex(*p) - complex(*q))
                     for p, q in zip(case["eigenvalues_identified"], ev_true))
        assert ev_err < 1e-7, f"eigenvalue mismatch {ev_err}"
        cases.append(case)

    # c) paper benchmark, uniform input, white output noise ----------------------------
    i, j = 4, 100
    T = j + 2 * i - 1
    rng = np.random.default_rng(NOISY_SEED)
    u = rng.uniform(-0.5, 0.5, size=(T, 1))          # drawn first
    noise = rng.normal(0.0, NOISY_SIGMA, size=(T, 1))  # drawn second
    y = simulate(*paper_sys, u) + noise
    case, res, h_id = make_case("paper_noisy", u, y, 2, i, paper_sys,
                                extra={"seed": NOISY_SEED, "noise_sigma": NOISY_SIGMA})
    h_true = markov(*paper_sys)
    err15 = max(abs(h_id[k][0, 0] - h_true[k][0, 0]) for k in range(1, 6))
    print(f"[paper_noisy] seed={NOISY_SEED} sigma={NOISY_SIGMA} T={T}: max |h_k err| "
          f"k=1..5 = {err15:.3e}; consistency = {case['consistency']:.3e}; eigenvalues = "
          f"{case['eigenvalues_identified']}")
    assert err15 < 0.05  # sanity only (NOTES: median ~5e-3 at this sigma and j)
    cases.append(case)

    golden = {"generator": "scripts/golden.py", **versions,
              "seeds": {"random_mimo": [c[4] for c in RANDOM_CASES],
                        "paper_noisy": NOISY_SEED},
              "cases": cases}
    with open(os.path.join(out_dir, "golden_ident.json"), "w") as f:
        json.dump(golden, f, indent=1)
    # The paper's example as a data file for the README's quick start.
    paper = golden["cases"][0]
    with open(os.path.join(out_dir, "paper_eq18.dat"), "w") as f:
        f.write("# The paper's example: inputs of eq. 18 (MATLAB rand, state 0, four decimals) and the\n")
        f.write("# outputs of eq. 17 simulated from x(0) = 0 (scripts/golden.py, case paper_eq18).\n")
        f.write("u y\n")
        for u, y in zip(paper["u"], paper["y"]):
            f.write(f"{u[0]!r} {y[0]!r}\n")
        f.write("\n")

    # TABLE II -------------------------------------------------------------------------
    rows = []
    for idx, paper_row in enumerate(TABLE2_PAPER):
        row = idx + 1
        delta = round(-0.3 + 0.1 * (row - 1), 1)
        assert abs(paper_row[5] - delta) < 1e-12, "transcription: tar1 != delta"
        hs = markov(A_PAPER + delta * E_FAULT, B_PAPER, C_PAPER, D_PAPER, count=6)
        exact = [float(h[0, 0]) for h in hs[1:6]]
        rows.append({"row": row, "delta": delta, "paper": list(paper_row[:5]),
                     "exact": exact})
    abs37 = max(abs(r["paper"][k] - r["exact"][k]) for r in rows[:37] for k in (2, 3, 4))
    rel49 = max(abs(r["paper"][k] - r["exact"][k]) / abs(r["exact"][k])
                for r in rows[37:49] for k in (2, 3, 4))
    print(f"[table2] rows 1-37, Inp3..Inp5: max |paper - exact| = {abs37:.4f} (limit 0.006)")
    print(f"[table2] rows 38-49, Inp3..Inp5: max relative diff = {100 * rel49:.2f} % "
          f"(limit 2 %)")
    assert abs37 <= 0.006 and rel49 <= 0.02
    print("[table2] exact h1..h5 of A + delta*E (h2 = -1.2 + delta; the paper prints 1.00):")
    print("  row  delta       h1        h2          h3          h4          h5")
    for r in rows:
        h = r["exact"]
        assert abs(h[1] - (-1.2 + r["delta"])) < 1e-12
        print(f"  {r['row']:3d}  {r['delta']:5.1f}  {h[0]:7.3f}  {h[1]:8.3f}  {h[2]:10.4f}  "
              f"{h[3]:10.4f}  {h[4]:10.4f}")
    table = {"generator": "scripts/golden.py", **versions,
             "direction": mat(E_FAULT), "rows": rows}
    with open(os.path.join(out_dir, "table2.json"), "w") as f:
        json.dump(table, f, indent=1)
        f.write("\n")
    print("wrote tests/data/golden_ident.json, paper_eq18.dat and table2.json")


if __name__ == "__main__":
    main()
