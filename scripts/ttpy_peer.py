#!/usr/bin/env python3
"""The control step of the authors' library (ttpy 1.2.1) on the cases of `ergodic bench peers`.

Usage (from the repository root; the first run builds ttpy, about 3 minutes):

    python3 scripts/ttpy_peer.py --out /tmp/ttpy-peers.csv
    target/release/ergodic bench peers --ttpy /tmp/ttpy-peers.csv

Install: when `import tt` fails, this script installs what it needs and re-runs itself in a
virtual environment at target/ttpy-venv ($TTPY_VENV if set): Debian's gfortran, liblapack-dev and libblas-dev
(apt-get, when gfortran is missing; needs root), then scripts/ttpy-requirements.txt, then
ttpy==1.2.1 from PyPI with --no-build-isolation (its setup.py imports numpy.distutils) and two
Fortran flags its sources need with gfortran >= 10: -fallow-argument-mismatch, and an include
of the build directory where numpy.distutils leaves the library's .mod files (it looks for
them under a directory named for "3.1" on Python 3.11). numpy.distutils needs Python 3.11 or
older (tested with 3.11.7). Nothing beyond PyPI and Debian's packages is fetched.

What it implements, per case (the same names, densities, seeds and starts as
tools/src/bench_peers.rs; the means come from the engine's xoshiro256** generator, ported below,
so the 6D mixtures are the very ones `bench table2` and `bench peers` use):

- W-hat: the density at the N = 10 Gauss-Legendre nodes per axis, times the quadrature
  weights, by ttpy's `rect_cross.cross` at eps = 1e-2 (nswp = 5, kickrank = 1, restarted from
  its own rounding at 1e-3 until it changes by less than 1e-2, relative), normalised to mass 1,
  and each core contracted with the cosines at the nodes (the paper's eq. 7); then rounded at
  1e-2. As in the authors' notebook (Ergodic_Exploration_using_TT, Shetty, Silverio, Calinon),
  except that the notebook rounds W-hat at 1e-1 and stops the restarts on an absolute change.
- Lambda_k = (1 + |k|^2)^(-(d+1)/2) by `rect_cross.cross` at eps = 1e-4 (nswp = 15), rounded
  at 1e-2, as the notebook does.
- The step, timed, as the notebook's control loop: Phi(x) and its d partial derivatives as
  rank-1 trains (`tt.vector.from_list`); W(t) += Phi(x) (ttpy's addition, rank + 1); every
  `--round-every` steps (5, the notebook's flush_every) `round(eps=1e-4, rmax)` with
  rmax = d (max rank of W-hat + 2), and every int(100 / u_max) steps `round(eps=1e-1, rmax)`;
  then (W(t) - t W-hat) (.) Lambda in TT (ttpy's elementwise product), b_i = tt.dot of it with
  each derivative train, the velocity u_max b / |b| blended with the notebook's pull back to
  the centre near the faces (alpha = 20, c = L / 20), and x + u dt clipped to the box, fed
  back as the next state. The metric (the notebook computes it after its timer stops) is not
  part of the timed step.
- Timing: `time.perf_counter` around each step; `--warmup` untimed steps (100), then `--steps`
  timed ones (3000); the median, the 99th percentile (nearest rank) and the maximum, as
  `ergodic bench peers` reports its own, and the mean: with a rounding every 5th step the
  median is a step without one, the mean carries the roundings' share.

u_max = 0.1 and dt = 0.01 on the unit box, as the Rust benchmarks. Output: a CSV with the header
`case,dims,k,nodes,what_ranks,w_rmax,steps,mean_s,median_s,p99_s,max_s`, one row per case, which
`ergodic bench peers --ttpy FILE` reads (it needs case, median_s, p99_s and max_s).
"""

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = Path(os.environ.get("TTPY_VENV", ROOT / "target" / "ttpy-venv"))
REQUIREMENTS = ROOT / "scripts" / "ttpy-requirements.txt"


def ensure_ttpy():
    """Imports ttpy, installing it into target/ttpy-venv and re-running there when missing."""
    try:
        import tt  # noqa: F401

        return
    except ImportError:
        pass
    py = VENV / "bin" / "python"
    if Path(sys.executable).resolve() == py.resolve() and os.environ.get("TTPY_PEER_INSTALLED"):
        sys.exit("ttpy is still not importable after installing it into " + str(VENV))
    if subprocess.run(["which", "gfortran"], capture_output=True).returncode != 0:
        subprocess.run(["apt-get", "update", "-qq"], check=True)
        subprocess.run(
            ["apt-get", "install", "-y", "-qq", "gfortran", "liblapack-dev", "libblas-dev"],
            check=True,
        )
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    pip = [str(py), "-m", "pip", "install", "-q"]
    subprocess.run(pip + ["-r", str(REQUIREMENTS)], check=True)
    # numpy.distutils leaves the library's .mod files under build/temp.<platform>-<X.Y>
    # (setuptools 59) and the extension's compile does not look there.
    v = sys.version_info
    flags = f"-fallow-argument-mismatch -Ibuild/temp.linux-x86_64-{v.major}.{v.minor}"
    env = dict(os.environ, FFLAGS=flags, F90FLAGS=flags)
    subprocess.run(pip + ["--no-build-isolation", "ttpy==1.2.1"], check=True, env=env)
    env = dict(os.environ, TTPY_PEER_INSTALLED="1")
    os.execve(str(py), [str(py), __file__] + sys.argv[1:], env)


ensure_ttpy()

import numpy as np  # noqa: E402
import tt  # noqa: E402
from tt.cross import rect_cross  # noqa: E402

MASK = (1 << 64) - 1


class Rng:
    """The engine's generator (engine/src/rng.rs): xoshiro256** seeded by SplitMix64."""

    def __init__(self, seed):
        z = seed
        s = []
        for _ in range(4):
            z = (z + 0x9E3779B97F4A7C15) & MASK
            x = z
            x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & MASK
            x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & MASK
            s.append(x ^ (x >> 31))
        self.s = s

    def next_u64(self):
        s = self.s
        rotl = lambda v, k: ((v << k) | (v >> (64 - k))) & MASK  # noqa: E731
        result = (rotl((s[1] * 5) & MASK, 7) * 9) & MASK
        t = (s[1] << 17) & MASK
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = rotl(s[3], 45)
        return result

    def uniform_in(self, lo, hi):
        return lo + (hi - lo) * ((self.next_u64() >> 11) * (1.0 / (1 << 53)))


# name, d, K, mixture components (0: uniform), variance: as CASES in tools/src/bench_peers.rs
CASES = [
    ("6d-gmm2", 6, 10, 2, 0.005),
    ("6d-gmm4", 6, 10, 4, 0.005),
    ("6d-gmm6", 6, 10, 6, 0.005),
    ("6d-uniform", 6, 10, 0, 0.0),
    ("15d-gauss", 15, 5, 1, 0.015),
]
NODES = 10
U_MAX, DT, L = 0.1, 0.01, 1.0


def means_of(d, comps):
    if d == 15:
        return np.full((1, d), 0.5)
    rng = Rng(1000 + d * 10 + comps)
    return np.array([[rng.uniform_in(0.2, 0.8) for _ in range(d)] for _ in range(comps)])


def x0_of(d):
    if d == 15:
        return np.array([0.3 + 0.4 * (i % 2) for i in range(d)])
    return np.full(d, 0.5)


def pdf_of(d, comps, variance, means):
    """The isotropic mixture's density, vectorised over rows of points (M, d)."""
    if comps == 0:
        return lambda x: np.ones(x.shape[0])
    norm = (2 * np.pi * variance) ** (-d / 2)

    def p(x):
        sq = ((x[:, None, :] - means[None, :, :]) ** 2).sum(axis=2)
        return norm * np.exp(-0.5 * sq / variance).mean(axis=1)

    return p


def what_tt(d, k, pdf):
    """W-hat by cross on the quadrature grid, then eq. 7 core by core."""
    x, w = np.polynomial.legendre.leggauss(NODES)
    xn, wn = 0.5 * L * (x + 1.0), 0.5 * L * w

    def grid(idx):
        idx = idx.astype(int)
        return pdf(xn[idx]) * np.prod(wn[idx], axis=1)

    init = tt.rand(NODES, d, r=1)
    while True:
        p = rect_cross.cross(grid, x0=init, nswp=5, kickrank=1, eps=1e-2, verbose=False)
        done = (p - init).norm() < 1e-2 * p.norm()
        init = 1 * p.round(1e-3)
        if done:
            break
    ones = tt.vector.from_list([np.ones(NODES).reshape(1, -1, 1)] * d)
    p = p * (1 / tt.dot(ones, p))
    phi = np.cos(np.pi * np.outer(xn, np.arange(k)) / L)  # (N, K)
    cores = [np.einsum("anb,nk->akb", c, phi) for c in tt.vector.to_list(p)]
    return tt.vector.from_list(cores).round(1e-2)


def lambda_tt(d, k):
    def lam(idx):
        idx = idx.reshape(-1, d)
        return (1 + np.linalg.norm(idx, axis=1) ** 2) ** (-(d + 1) / 2)

    init = tt.rand(k, d, r=1)
    lam_tt = rect_cross.cross(lam, x0=init, nswp=15, kickrank=1, eps=1e-4, verbose=False)
    return lam_tt.round(1e-2)


def pull_to_centre(x, alpha=20, c=L / 20):
    weight = np.tanh(alpha * (x - c)) / 2 + np.tanh(alpha * (L - c - x)) / 2
    dx = -np.tanh(alpha * (x - c)) / 2 + np.tanh(alpha * (L - c - x)) / 2
    return weight, dx


def run_case(d, k, what, lam, x0, warmup, steps, round_every):
    ks = np.arange(k)
    rmax = int(d * (np.max(what.r) + 2))
    wt = 0 * tt.rand(what.n, what.d, r=1)
    x = x0.copy()
    ct = 0
    times = []
    for i in range(warmup + steps):
        t1 = time.perf_counter()
        ct += 1
        cos = [np.cos(np.pi * xi * ks / L).reshape(1, -1, 1) for xi in x]
        dcos = [((-np.pi / L) * ks * np.sin(np.pi * xi * ks / L)).reshape(1, -1, 1) for xi in x]
        phi = tt.vector.from_list(cos)
        dphi = []
        for j in range(d):
            cores = cos[:]
            cores[j] = dcos[j]
            dphi.append(tt.vector.from_list(cores))
        wt = wt + phi
        if (ct + 1) % round_every == 0:
            wt = wt.round(eps=1e-4, rmax=rmax)
        if (ct + 1) % int(100 / U_MAX) == 0:
            wt = wt.round(eps=1e-1, rmax=rmax)
        vdw = (wt - what * ct) * lam
        b = np.array([tt.dot(vdw, dphi[j]) for j in range(d)])
        u_erg = -(U_MAX / (np.linalg.norm(b) + 1e-10)) * b
        weight, centre = pull_to_centre(x)
        centre = U_MAX * centre / (np.linalg.norm(centre) + 1e-8)
        u = u_erg * weight + centre * (1 - weight)
        u = U_MAX * u / (np.linalg.norm(u) + 1e-8)
        x = np.clip(x + DT * u, 0.0, L)
        t2 = time.perf_counter()
        if i >= warmup:
            times.append(t2 - t1)
    mean = sum(times) / len(times)
    times.sort()
    n = len(times)
    p99 = times[min(n, max(1, int(np.ceil(0.99 * n)))) - 1]
    return mean, times[n // 2], p99, times[-1], rmax


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="ttpy-peers.csv", help="CSV for `ergodic bench peers --ttpy`")
    ap.add_argument("--steps", type=int, default=3000, help="timed steps per case")
    ap.add_argument("--warmup", type=int, default=100, help="untimed steps first")
    ap.add_argument("--round-every", type=int, default=5, help="steps between roundings of W(t)")
    ap.add_argument("--cases", default="", help="comma-separated case names (default: all)")
    args = ap.parse_args()
    want = set(filter(None, args.cases.split(",")))
    rows = []
    print(f"ttpy {getattr(tt, '__version__', '1.2.1')}, numpy {np.__version__}", file=sys.stderr)
    for name, d, k, comps, var in CASES:
        if want and name not in want:
            continue
        np.random.seed(0)  # ttpy's cross starts from tt.rand
        means = means_of(d, comps)
        what = what_tt(d, k, pdf_of(d, comps, var, means))
        lam = lambda_tt(d, k)
        mean, med, p99, mx, rmax = run_case(
            d, k, what, lam, x0_of(d), args.warmup, args.steps, args.round_every
        )
        ranks = "-".join(str(r) for r in what.r)
        print(
            f"{name}: W-hat ranks {ranks}, Lambda ranks {'-'.join(map(str, lam.r))}, "
            f"rmax {rmax}: mean {mean * 1e6:.0f} us, median {med * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, "
            f"max {mx * 1e6:.0f} us",
            file=sys.stderr,
        )
        rows.append(
            f"{name},{d},{k},{NODES},{ranks},{rmax},{args.steps},{mean:e},{med:e},{p99:e},{mx:e}"
        )
    with open(args.out, "w") as f:
        f.write("# ttpy 1.2.1, scripts/ttpy_peer.py\n")
        f.write("case,dims,k,nodes,what_ranks,w_rmax,steps,mean_s,median_s,p99_s,max_s\n")
        f.write("".join(r + "\n" for r in rows))
    print(f"written to {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
