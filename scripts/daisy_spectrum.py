#!/usr/bin/env python3
"""Why the tracked path cannot converge on the real MIMO records (docs/performance.md,
*Real records*): the spectrum of G = H Hᵀ around r = 2mi + n, how far the dominant
r-dimensional subspace turns from one window to the next, and how many warm-started
subspace-iteration steps (with g guard vectors and a Rayleigh–Ritz extraction) reach a
given angle to it.

    python3 scripts/daisy_spectrum.py            # evaporator and glassfurnace, as commissioned

Reads ../shared/data/daisy in place (research-use data); needs NumPy. Channels are centred
and scaled to unit RMS over the record, as `identify --remove-mean` with RMS scaling does.
"""
import argparse
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DAISY = os.environ.get("MARKOV_FDI_SHARED", os.path.join(HERE, "..", "..", "shared"))
# name, columns (inputs then outputs), m, l, n, i, j: the commissioned windows
# (scripts/commission_daisy.sh, docs/commissioning.md).
RECORDS = [
    ("evaporator", [0, 1, 2, 3, 4, 5], 3, 3, 7, 14, 400),
    ("glassfurnace", [1, 2, 3, 4, 5, 6, 7, 8, 9], 3, 6, 7, 14, 150),
]


def hankel(data, t0, i, j):
    window = data[t0:t0 + j + 2 * i - 1]
    return np.vstack([window[b:b + j].T for b in range(2 * i)])


def sin_angle(q, u):
    """Sine of the largest principal angle between span(u) and span(q) (both orthonormal)."""
    return np.linalg.norm(u - q @ (q.T @ u), 2)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--start", type=int, default=200, help="first window's first sample")
    ap.add_argument("--steps", type=int, default=8, help="subspace-iteration steps to show")
    args = ap.parse_args()
    for name, cols, m, l, n, i, j in RECORDS:
        path = os.path.join(DAISY, "data", "daisy", f"{name}.dat")
        data = np.loadtxt(path)[:, cols]
        data = data - data.mean(0)
        data = data / np.sqrt((data ** 2).mean(0))
        r = 2 * m * i + n
        h0, h1 = hankel(data, args.start, i, j), hankel(data, args.start + 1, i, j)
        g0, g1 = h0 @ h0.T, h1 @ h1.T
        lam0, u0 = np.linalg.eigh(g0)
        lam0, u0 = lam0[::-1], u0[:, ::-1]
        lam1, u1 = np.linalg.eigh(g1)
        lam1, u1 = lam1[::-1], u1[:, ::-1]
        print(f"{name} (m, l, n, i, j) = ({m}, {l}, {n}, {i}, {j}): d = {g0.shape[0]}, r = {r}")
        print(f"  lambda_(r+1)/lambda_r = {lam0[r] / lam0[r - 1]:.4f}; "
              f"lambda_(r+g+1)/lambda_r for g = 8, 16, 32, 48: "
              + ", ".join(f"{lam0[r + g] / lam0[r - 1]:.3f}" for g in (8, 16, 32, 48)))
        print(f"  one slide turns the dominant r-subspace by sin = "
              f"{sin_angle(u0[:, :r], u1[:, :r]):.3f}")
        print(f"  warm-started subspace iteration, sin of the angle after 1..{args.steps} steps:")
        for g in (0, 8, 16, 32, 48):
            q = u0[:, :r + g].copy()
            errs = []
            for _ in range(args.steps):
                q, _ = np.linalg.qr(g1 @ q)
                _, vecs = np.linalg.eigh(q.T @ g1 @ q)
                errs.append(sin_angle(q @ vecs[:, ::-1][:, :r], u1[:, :r]))
            print(f"    g = {g:2d}: " + " ".join(f"{e:.1e}" for e in errs))


if __name__ == "__main__":
    main()
