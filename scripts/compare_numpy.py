#!/usr/bin/env python3
"""markov-fdi against NumPy on the same data, in the same run: time per window and the
largest difference of the Markov parameters.

For each case (m, l, n, i, j) the script
  * draws a seeded random stable minimal system (the paper's plant, eq. 17, for
    (m, l, n) = (1, 1, 2)), drives it with a uniform input in [0, 1) and adds white
    output noise of std --sigma, and writes the samples to a data file;
  * identifies WINDOWS consecutive sliding windows of T = j + 2i - 1 samples with NumPy,
    written as a NumPy user would: per window the block Hankel matrix H, then either the
    SVD of H directly or a QR of H^T first and the SVD of the small triangular factor
    (whichever is faster at that size: both are timed on the first windows and the
    faster one is used), then the intersection and the least squares of the reference
    form (shared/paper/NOTES.md); the Markov parameters h_0..h_K;
  * runs `markov-fdi identify --sliding --timing` on the same file (the path the service
    uses: tracked, with batch fallback), which reports the time spent identifying per
    window (push, identify, Markov parameters; output excluded) and prints h_0..h_K of
    every window;
  * prints per window: NumPy's time, markov-fdi's time, their ratio, markov-fdi's whole
    command time per window (process start, parsing and JSON output included), the
    largest |h_k(markov-fdi) - h_k(NumPy)| / max(1, max |h_k(NumPy)|) over all windows
    and k, and how many windows each path identified.

The first window of a stream is identified from scratch by markov-fdi (batch path); its
share of the time is included. NumPy and the binary run one after the other on this
machine, each timed over all windows (NumPy: time.perf_counter around the loop).

Run from the repository root (builds nothing itself):
    cargo build --release
    OPENBLAS_NUM_THREADS=1 python3 scripts/compare_numpy.py               # noise-free
    OPENBLAS_NUM_THREADS=1 python3 scripts/compare_numpy.py --sigma 0.01  # output noise
    ... --method po-moesp  # both sides PO-MOESP (NumPy's: scripts/po_moesp.py, Python loops)
One BLAS thread: on 2 cores the threaded BLAS only slows these small products down (it
favours NumPy). Each side runs --repeat times (default 3); medians are printed.
Needs numpy only. Versions and seeds are printed with the results.
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

K = 8  # Markov parameters h_1..h_K compared (h_0 = D too)

A_PAPER = np.array([[-0.2, 0.3], [1.0, 0.0]])
B_PAPER = np.array([[1.0], [0.0]])
C_PAPER = np.array([[1.0, -1.0]])

DEFAULT_CASES = [(1, 1, 2, 4, 16), (1, 1, 2, 4, 1000), (2, 2, 4, 6, 200), (3, 3, 6, 8, 400)]


def random_system(rng, n, m, l):
    """Stable A = Q blkdiag(rotations, reals) Q^T (moduli in [0.3, 0.85]), random B, C."""
    blocks = []
    k = 0
    while k < n:
        rho = rng.uniform(0.3, 0.85)
        if k + 1 < n:
            th = rng.uniform(0.2, 2.8)
            blocks.append(rho * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]))
            k += 2
        else:
            blocks.append(np.array([[-rho]]))
            k += 1
    blk = np.zeros((n, n))
    k = 0
    for b in blocks:
        q = b.shape[0]
        blk[k:k + q, k:k + q] = b
        k += q
    q_mat, r_mat = np.linalg.qr(rng.standard_normal((n, n)))
    q_mat = q_mat * np.sign(np.diag(r_mat))
    a = q_mat @ blk @ q_mat.T
    b = rng.uniform(-1, 1, (n, m))
    c = rng.uniform(-1, 1, (l, n))
    return a, b, c, np.zeros((l, m))


def simulate(a, b, c, d, u, sigma, rng):
    x = np.zeros(a.shape[0])
    y = np.empty((u.shape[0], c.shape[0]))
    for t in range(u.shape[0]):
        y[t] = c @ x + d @ u[t]
        x = a @ x + b @ u[t]
    return y + sigma * rng.standard_normal(y.shape)


def hankel(z, start, i, j):
    """2p x j block Hankel of the window starting at `start` (rows: [u; y] per block)."""
    w = z.shape[1]
    h = np.empty((2 * i * w, j))
    for blk in range(2 * i):
        h[blk * w:(blk + 1) * w, :] = z[start + blk:start + blk + j, :].T
    return h


def left_singular(h, variant):
    """Full U (2p x 2p) and s of H, by SVD of H or by QR of H^T then SVD of R^T."""
    if variant == "svd":
        u, s, _ = np.linalg.svd(h, full_matrices=(h.shape[1] < h.shape[0]))
        return u, s
    r = np.linalg.qr(h.T, mode="r")  # H^T = Q R: H H^T = R^T R
    u, s, _ = np.linalg.svd(r.T)
    return u, s


def identify(h, m, l, n, i, variant):
    p = (m + l) * i
    r = 2 * m * i + n
    u, s = left_singular(h, variant)
    s_full = np.zeros(2 * p)
    s_full[:len(s)] = s
    u11, u12 = u[:p, :r], u[:p, r:2 * p]
    w = u[:, :r] * s_full[:r]
    uq = np.linalg.svd(u12.T @ (u11 * s_full[:r]))[0][:, :n]
    t = uq.T @ u12.T
    lhs = np.vstack([t @ w[m + l:p + m + l], w[p + m:p + m + l]])
    rhs = np.vstack([t @ w[:p], w[p:p + m]])
    theta = np.linalg.lstsq(rhs.T, lhs.T, rcond=None)[0].T
    a, b = theta[:n, :n], theta[:n, n:]
    c, d = theta[n:, :n], theta[n:, n:]
    hs = [d]
    x = b
    for _ in range(K):
        hs.append(c @ x)
        x = a @ x
    return np.array(hs)


# Extra arguments of every `markov-fdi identify` run.
EXTRA = []
# The subspace algorithm of both sides (--method).
METHOD = "intersection"


def numpy_window(z, s, m, l, n, i, j, variant):
    """h_0..h_K of the window starting at sample s, by the --method in NumPy."""
    if METHOD == "intersection":
        return identify(hankel(z, s, i, j), m, l, n, i, variant)
    # PO-MOESP: the independent implementation of scripts/po_moesp.py.
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import po_moesp
    w = z[s:s + j + 2 * i - 1]
    a, b, c, d, _ = po_moesp.po_moesp(w[:, :m], w[:, m:], i, n)
    return np.array(po_moesp.markov(a, b, c, d, K))


def run_case(binary, m, l, n, i, j, windows, sigma, seed, tmp, repeat):
    rng = np.random.default_rng(seed)
    if (m, l, n) == (1, 1, 2):
        a, b, c, d = A_PAPER, B_PAPER, C_PAPER, np.zeros((1, 1))
    else:
        a, b, c, d = random_system(rng, n, m, l)
    big_t = j + 2 * i - 1
    samples = big_t + windows - 1
    u = rng.uniform(0.0, 1.0, (samples, m))
    y = simulate(a, b, c, d, u, sigma, rng)
    z = np.hstack([u, y])
    path = os.path.join(tmp, f"case_{m}{l}{n}_{i}_{j}.dat")
    np.savetxt(path, z, fmt="%.17g")

    # NumPy: pick the faster variant on a few windows, then time all of them.
    probe = min(windows, 50)
    cost = {}
    for variant in (("svd", "qr") if METHOD == "intersection" else ("lq",)):
        t0 = time.perf_counter()
        for s in range(probe):
            numpy_window(z, s, m, l, n, i, j, variant)
        cost[variant] = time.perf_counter() - t0
    variant = min(cost, key=cost.get)
    ref = np.empty((windows, K + 1, l, m))
    numpy_runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for s in range(windows):
            ref[s] = numpy_window(z, s, m, l, n, i, j, variant)
        numpy_runs.append(1e6 * (time.perf_counter() - t0) / windows)
    numpy_us = statistics.median(numpy_runs)

    cmd = [binary, "identify", "--data", path, "--inputs", str(m), "--outputs", str(l),
           "--block-rows", str(i), "--order", str(n), "--sliding", "--window", str(big_t),
           "--markov", str(K), "--timing"] + EXTRA
    rust_runs, wall_runs = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = subprocess.run(cmd, capture_output=True, text=True, check=True)
        wall_runs.append(1e6 * (time.perf_counter() - t0) / windows)
        summary = json.loads(out.stderr.strip().splitlines()[-1])
        rust_runs.append(summary["identify_ns_per_window"] / 1000.0)
    wall_us = statistics.median(wall_runs)
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(lines) == windows, (len(lines), windows)
    diff = 0.0
    for s, line in enumerate(lines):
        got = np.array(line["markov"])
        scale = max(1.0, np.abs(ref[s]).max())
        diff = max(diff, np.abs(got - ref[s]).max() / scale)
    rust_us = statistics.median(rust_runs)
    return {
        "case": (m, l, n, i, j), "windows": windows, "numpy_variant": variant,
        "numpy_us": numpy_us, "rust_us": rust_us, "ratio": numpy_us / rust_us,
        "rust_wall_us": wall_us, "max_diff": diff,
        "tracked": summary["tracked"], "batch": summary["batch"],
        "steps": summary["steps_per_tracked_window"],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--binary", default="target/release/markov-fdi")
    ap.add_argument("--sigma", type=float, default=0.0, help="output noise std")
    ap.add_argument("--windows", type=int, default=2000, help="windows per case")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--guard-rate", type=float, default=None,
                    help="passed to identify --guard-rate (1: no guard vectors)")
    ap.add_argument("--method", choices=["intersection", "po-moesp"], default="intersection",
                    help="the subspace algorithm of both sides (po-moesp: NumPy's is "
                         "scripts/po_moesp.py's)")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs of each side per case; the medians are reported")
    ap.add_argument("--case", action="append", default=[],
                    help="m,l,n,i,j (repeatable); default: the four sizes of the issue")
    args = ap.parse_args()
    if not os.path.exists(args.binary):
        sys.exit(f"{args.binary} not found: run `cargo build --release` first")
    cases = [tuple(int(v) for v in c.split(",")) for c in args.case] or DEFAULT_CASES
    if args.guard_rate is not None:
        EXTRA.extend(["--guard-rate", str(args.guard_rate)])
    global METHOD
    METHOD = args.method.replace("-", "_")
    EXTRA.extend(["--method", args.method])
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    print(f"# numpy {np.__version__}, python {platform.python_version()}, "
          f"OPENBLAS_NUM_THREADS={threads}, method {args.method}, sigma {args.sigma}, "
          f"seed {args.seed}, "
          f"{args.windows} windows per case, K = {K}, median of {args.repeat} runs")
    print("| m, l, n, i, j | NumPy µs/window (variant) | markov-fdi µs/window | ratio "
          "| markov-fdi whole command µs/window | max rel. difference | tracked / batch "
          "| steps per tracked window |")
    print("|---|---|---|---|---|---|---|---|")
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for (m, l, n, i, j) in cases:
            res = run_case(args.binary, m, l, n, i, j, args.windows, args.sigma, args.seed, tmp,
                           args.repeat)
            results.append(res)
            print(f"| {m}, {l}, {n}, {i}, {j} | {res['numpy_us']:.1f} ({res['numpy_variant']}) "
                  f"| {res['rust_us']:.2f} | {res['ratio']:.0f}x | {res['rust_wall_us']:.1f} "
                  f"| {res['max_diff']:.1e} | {res['tracked']} / {res['batch']} "
                  f"| {res['steps']:.2f} |", flush=True)
    by_case = {r["case"][:4] + (r["case"][4],): r for r in results}
    short, long_ = by_case.get((1, 1, 2, 4, 16)), by_case.get((1, 1, 2, 4, 1000))
    if short and long_:
        print(f"# markov-fdi time(j=1000) / time(j=16) at i = 4: "
              f"{long_['rust_us'] / short['rust_us']:.2f}; NumPy: "
              f"{long_['numpy_us'] / short['numpy_us']:.2f}")


if __name__ == "__main__":
    main()
