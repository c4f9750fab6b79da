#!/usr/bin/env python3
"""PO-MOESP in NumPy, independent of markov-fdi: golden values for its tests, and the
accuracy of the Markov parameters against the paper's intersection algorithm and N4SID.

The method (Verhaegen 1994; markov-fdi's src/numeric/ident/po_moesp.rs has the same in
words), written as a NumPy user would, from the data rather than from H H^T:
  * block Hankel H (2p x j, block row b = [u(t+b); y(t+b)]); its rows regrouped as
    Z = [U_f; P; Y_f] (future inputs, the past blocks 0..i, future outputs);
  * LQ of Z by NumPy's QR of Z^T (Z = R^T Q^T); L32 = the Y_f rows, P columns of R^T;
  * Gamma = the first n left singular vectors of L32 (SVD); A = lstsq(Gamma[:-l],
    Gamma[l:]); C = Gamma[:l];
  * x0, B, D by lstsq on the window's samples: y(t) = C A^t x0 + sum_(k<t) C A^(t-1-k) B
    u(k) + D u(t), regressors built column by column by simulating the model with unit
    parameters;
  * Markov parameters h_0 = D, h_k = C A^(k-1) B (basis-free).

Modes (run from the repository root):
  python3 scripts/po_moesp.py golden
      writes tests/data/golden_po_moesp.json (cases with their data, h_0..h_10 and the
      singular values of L32); needs numpy only.
  python3 scripts/po_moesp.py peers [--seeds 20]
      the paper plant (eq. 17), input uniform in [-0.5, 0.5), white output noise: median
      over seeds of max_k |h_k - h_k(true)| (k = 1..5) at sigma = 0.01, N = 107 and
      sigma = 0.05, N = 407 (i = 4), for markov-fdi's intersection and po_moesp
      (`markov-fdi identify`, release build: `cargo build --release` first), this
      file's NumPy PO-MOESP, nfoursid (`pip install nfoursid pandas`) and SIPPY's
      N4SID, MOESP and CVA with f = 4 and D estimated (`pip install sippy-unipi`); a peer
      that is not installed is left out with a note. The same data for every method.
      Then po_moesp against each peer paired over the seeds: how often its error is the
      smaller (two-sided sign test) and the ratio of the medians with a 95 % bootstrap
      interval. docs/po_moesp.md's figures: --seeds 1000 (2 min 40 s).
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compare_numpy import simulate  # noqa: E402  (the same simulation, one place)

A_PAPER = np.array([[-0.2, 0.3], [1.0, 0.0]])
B_PAPER = np.array([[1.0], [0.0]])
C_PAPER = np.array([[1.0, -1.0]])
D_PAPER = np.zeros((1, 1))
K = 10


def hankel(z, i, j):
    w = z.shape[1]
    h = np.empty((2 * i * w, j))
    for blk in range(2 * i):
        h[blk * w:(blk + 1) * w, :] = z[blk:blk + j, :].T
    return h


def po_moesp(u, y, i, n):
    """(A, B, C, D, singular values of L32) from the samples u (T x m), y (T x l)."""
    t_len, m = u.shape
    l = y.shape[1]
    j = t_len - 2 * i + 1
    h = hankel(np.hstack([u, y]), i, j)
    w = m + l
    uf = [w * b + c for b in range(i, 2 * i) for c in range(m)]
    past = list(range(w * i))
    yf = [w * b + m + o for b in range(i, 2 * i) for o in range(l)]
    z = h[uf + past + yf, :]
    r = np.linalg.qr(z.T, mode="r")
    lower = r.T
    mi, p = m * i, w * i
    l32 = lower[mi + p:, mi:mi + p]
    gamma_full, s, _ = np.linalg.svd(l32)
    gamma = gamma_full[:, :n]
    a = np.linalg.lstsq(gamma[:-l], gamma[l:], rcond=None)[0]
    c = gamma[:l]
    # Regressors of (x0, vec B, vec D), column-major vec, by simulating unit parameters.
    q = n + n * m + l * m
    phi = np.zeros((t_len * l, q))
    col = 0
    for k in range(n):  # x0
        x = np.zeros(n)
        x[k] = 1.0
        for t in range(t_len):
            phi[t * l:(t + 1) * l, col] = c @ x
            x = a @ x
        col += 1
    for bc in range(m):  # B, column-major
        for br in range(n):
            e = np.zeros((n, m))
            e[br, bc] = 1.0
            x = np.zeros(n)
            for t in range(t_len):
                phi[t * l:(t + 1) * l, col] = c @ x
                x = a @ x + e @ u[t]
            col += 1
    for dc in range(m):  # D, column-major
        for dr in range(l):
            phi[np.arange(t_len) * l + dr, col] = u[:, dc]
            col += 1
    theta = np.linalg.lstsq(phi, y.reshape(-1), rcond=None)[0]
    b = theta[n:n + n * m].reshape((m, n)).T
    d = theta[n + n * m:].reshape((m, l)).T
    return a, b, c, d, s


def markov(a, b, c, d, k_max):
    hs = [d]
    x = b
    for _ in range(k_max):
        hs.append(c @ x)
        x = a @ x
    return hs


def random_system(rng, n, m, l):
    """Stable A = Q blkdiag(rotations, reals) Q^T (moduli in [0.3, 0.85]), random B, C, D."""
    blk = np.zeros((n, n))
    k = 0
    while k < n:
        rho = rng.uniform(0.3, 0.85)
        if k + 1 < n:
            th = rng.uniform(0.2, 2.8)
            blk[k:k + 2, k:k + 2] = rho * np.array([[np.cos(th), -np.sin(th)],
                                                    [np.sin(th), np.cos(th)]])
            k += 2
        else:
            blk[k, k] = -rho
            k += 1
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return (q @ blk @ q.T, rng.uniform(-1, 1, (n, m)), rng.uniform(-1, 1, (l, n)),
            rng.uniform(-0.5, 0.5, (l, m)))


def golden():
    cases = []
    specs = [
        # name, system seed (None: the paper's), m, l, n, i, T, sigma, data seed
        ("paper_noise_free", None, 1, 1, 2, 4, 107, 0.0, 1),
        ("paper_sigma_0.01", None, 1, 1, 2, 4, 107, 0.01, 2),
        ("paper_sigma_0.05", None, 1, 1, 2, 4, 407, 0.05, 3),
        ("mimo_2x2_n4", 5, 2, 2, 4, 6, 300, 0.01, 4),
        ("mimo_3x3_n6", 6, 3, 3, 6, 8, 500, 0.01, 5),
    ]
    for name, sys_seed, m, l, n, i, t_len, sigma, seed in specs:
        if sys_seed is None:
            a, b, c, d = A_PAPER, B_PAPER, C_PAPER, D_PAPER
        else:
            a, b, c, d = random_system(np.random.default_rng(sys_seed), n, m, l)
        rng = np.random.default_rng(seed)
        u = rng.uniform(-0.5, 0.5, (t_len, m))
        y = simulate(a, b, c, d, u, sigma, rng)
        ai, bi, ci, di, s = po_moesp(u, y, i, n)
        hs = markov(ai, bi, ci, di, K)
        truth = markov(a, b, c, d, K)
        err = max(np.abs(h - t).max() for h, t in zip(hs[1:6], truth[1:6]))
        print(f"{name}: max_k<=5 |h_k - true| = {err:.3e}, s(L32)[n] / s[0] = "
              f"{s[n] / s[0]:.3e}")
        if sigma == 0.0:
            assert err < 1e-9, err
        cases.append({
            "name": name, "m": m, "l": l, "n": n, "block_rows": i, "sigma": sigma,
            "u": u.tolist(), "y": y.tolist(),
            "markov": [h.tolist() for h in hs],
            "l32_singular_values": s.tolist(),
        })
    out = {
        "generator": "scripts/po_moesp.py golden",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cases": cases,
    }
    path = os.path.join("tests", "data", "golden_po_moesp.json")
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {path}")


def binary_markov(binary, u, y, i, n, method, tmp):
    path = os.path.join(tmp, "data.dat")
    np.savetxt(path, np.hstack([u, y]))
    out = subprocess.run(
        [binary, "identify", "--data", path, "--inputs", str(u.shape[1]), "--outputs",
         str(y.shape[1]), "--block-rows", str(i), "--order", str(n), "--markov", "5",
         "--method", method],
        check=True, capture_output=True, text=True).stdout
    return [np.array(h) for h in json.loads(out)["markov"]]


def peers(seeds):
    binary = os.path.join("target", "release", "markov-fdi")
    try:
        from nfoursid.nfoursid import NFourSID
        import pandas as pd
    except ImportError:
        NFourSID = None
        print("nfoursid not installed (pip install nfoursid pandas): its column is left out")
    try:
        import sippy_unipi
    except ImportError:
        sippy_unipi = None
        print("SIPPY not installed (pip install sippy-unipi): its columns are left out")
    sippy_methods = ["N4SID", "MOESP", "CVA"]
    truth = markov(A_PAPER, B_PAPER, C_PAPER, D_PAPER, 5)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for sigma, t_len in [(0.01, 107), (0.05, 407)]:
            errs = {"intersection": [], "po_moesp": [], "numpy_po_moesp": [], "nfoursid": []}
            errs.update({f"sippy_{k}": [] for k in sippy_methods})
            agree = 0.0
            for seed in range(seeds):
                rng = np.random.default_rng(1000 + seed)
                u = rng.uniform(-0.5, 0.5, (t_len, 1))
                y = simulate(A_PAPER, B_PAPER, C_PAPER, D_PAPER, u, sigma, rng)

                def err(hs):
                    return max(abs(float(np.asarray(h).reshape(-1)[0]) - float(t[0, 0]))
                               for h, t in zip(hs[1:6], truth[1:6]))
                for method in ["intersection", "po_moesp"]:
                    hs = binary_markov(binary, u, y, 4, 2, method.replace("_", "-"), tmp)
                    errs[method].append(err(hs))
                    if method == "po_moesp":
                        mine = hs
                ai, bi, ci, di, _ = po_moesp(u, y, 4, 2)
                ref = markov(ai, bi, ci, di, 5)
                errs["numpy_po_moesp"].append(err(ref))
                agree = max(agree, max(abs(float(np.asarray(a).reshape(-1)[0]) -
                                           float(b.reshape(-1)[0])) for a, b in zip(mine, ref)))
                if NFourSID is not None:
                    df = pd.DataFrame({"u": u[:, 0], "y": y[:, 0]})
                    nf = NFourSID(df, output_columns=["y"], input_columns=["u"],
                                  num_block_rows=4)
                    nf.subspace_identification()
                    ss, _ = nf.system_identification(rank=2)
                    errs["nfoursid"].append(err(markov(ss.a, ss.b, ss.c, ss.d, 5)))
                if sippy_unipi is not None:
                    for k in sippy_methods:
                        sm = sippy_unipi.system_identification(
                            y.T, u.T, k, SS_fixed_order=2, SS_f=4, SS_D_required=True)
                        errs[f"sippy_{k}"].append(
                            err(markov(sm.A, sm.B, sm.C, sm.D, 5)))
            med = {k: statistics.median(v) if v else None for k, v in errs.items()}
            rows.append((sigma, t_len, med, agree, errs))
    print(f"\nmedian over {seeds} seeds of max_k<=5 |h_k - h_k(true)|, paper plant, i = 4")
    cols = ["intersection", "po_moesp", "numpy_po_moesp", "nfoursid"] + [
        f"sippy_{k}" for k in sippy_methods]
    print("| sigma | N | markov-fdi intersection | markov-fdi po_moesp | NumPy PO-MOESP "
          "(this file) | nfoursid | SIPPY N4SID | SIPPY MOESP | SIPPY CVA |"
          " markov-fdi vs NumPy PO-MOESP, max diff |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for sigma, t_len, med, agree, _ in rows:
        f = [f"{med[k]:.2e}" if med[k] is not None else "n/a" for k in cols]
        print(f"| {sigma} | {t_len} | {' | '.join(f)} | {agree:.1e} |")
    paired(rows)
    print(f"\npython {platform.python_version()}, numpy {np.__version__}, seeds 1000.."
          f"{1000 + seeds - 1}")


def paired(rows):
    """markov-fdi's po_moesp against each peer on the same seeds: how often its error is
    the smaller (and the two-sided sign test's p), and the ratio of the medians with a
    95 % bootstrap interval over the seeds (2000 resamples, a fixed seed)."""
    from math import comb
    print("\npo_moesp against each peer, paired over the seeds")
    print("| sigma | N | peer | po_moesp smaller | sign test p | median ratio po_moesp / peer "
          "[95 % bootstrap] |")
    print("|---|---|---|---|---|---|")
    rng = np.random.default_rng(20261221)
    for sigma, t_len, _, _, errs in rows:
        mine = np.array(errs["po_moesp"])
        for peer in ["nfoursid", "sippy_N4SID", "sippy_MOESP", "sippy_CVA"]:
            if not errs[peer]:
                continue
            other = np.array(errs[peer])
            n = len(mine)
            wins = int(np.sum(mine < other))
            ties = int(np.sum(mine == other))
            m = n - ties
            k = min(wins, m - wins)
            p = min(1.0, 2 * sum(comb(m, x) for x in range(k + 1)) / 2 ** m) if m else 1.0
            idx = rng.integers(0, n, (2000, n))
            ratios = np.median(mine[idx], axis=1) / np.median(other[idx], axis=1)
            lo, hi = np.percentile(ratios, [2.5, 97.5])
            ratio = np.median(mine) / np.median(other)
            print(f"| {sigma} | {t_len} | {peer} | {wins} of {n} | {p:.2g} | "
                  f"{ratio:.3f} [{lo:.3f}, {hi:.3f}] |")


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=["golden", "peers"])
    ap.add_argument("--seeds", type=int, default=20)
    args = ap.parse_args()
    if args.mode == "golden":
        golden()
    else:
        peers(args.seeds)


if __name__ == "__main__":
    sys.exit(main())
