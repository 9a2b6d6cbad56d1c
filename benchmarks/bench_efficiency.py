"""Estimator efficiency against the Au uncertainty law: how far above the best possible 1-σ (Au 2017, well-separated
mode at high SNR: σ_f / f = √(ζ / (2π f T))) SSI-cov and pLSCF are, on one isolated mode and on two overlapping
ones, at 3-20 % damping (issue 22 (a): the frequency target max(0.5 %, 2 Au σ) needs an estimator within 2 σ).

Output-only data of known modes: each mode a discrete complex first-order state (pole exp(λ/fs)) driven by white
noise, four outputs y = Re(Φ x) plus 2 % sensor noise, 600 s at 20 Hz; ssi_cov with the modes as the prior (the
pipeline's call, its automatic selection), with the default Hankel rows (one period of the lowest mode) and with
half a period; pLSCF at its highest order, the pole nearest each mode among those with MAC >= 0.9 with its true
shape (picked by the truth: pLSCF's best case). Prints, per case and estimator, the RMS over seeds of the frequency
error in Au σ, its mean, and the damping RMS error (relative).

    nice -n 10 .venv/bin/python benchmarks/bench_efficiency.py            # 24 seeds (~2 min)
    .venv/bin/python benchmarks/bench_efficiency.py --quick                # 8 seeds
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np

from isolation_monitor.core.modal import mac_matrix
from isolation_monitor.core.oma.plscf import plscf
from isolation_monitor.core.oma.ssi import SsiConfig, ssi_cov

FS = 20.0
DURATION_S = 600.0
CASES = {
    "single 3 %": ((1.0, 0.03),),
    "single 10 %": ((1.0, 0.10),),
    "single 20 %": ((1.0, 0.20),),
    "two 20 %, 60 % apart": ((1.0, 0.20), (1.6, 0.20)),
    "two 20 %, 20 % apart (overlapping)": ((1.0, 0.20), (1.2, 0.20)),
}


def simulate(modes: tuple[tuple[float, float], ...], phi: np.ndarray, seed: int, n: int) -> np.ndarray:
    """(n, outputs) response of the modes to white noise, plus 2 % sensor noise."""
    lam = np.array([complex(-z * 2 * np.pi * f, 2 * np.pi * f * np.sqrt(1 - z * z)) for f, z in modes])
    rng = np.random.default_rng(seed)
    mu = np.exp(lam / FS)
    w = rng.normal(size=(n, len(modes))) + 1j * rng.normal(size=(n, len(modes)))
    x = np.zeros((n, len(modes)), complex)
    for t in range(1, n):
        x[t] = mu * x[t - 1] + w[t]
    y = np.real(x @ phi.T)
    return np.asarray(y + 0.02 * y.std() * rng.normal(size=y.shape))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=24, help="simulation seeds per case (default 24)")
    ap.add_argument("--quick", action="store_true", help="8 seeds")
    args = ap.parse_args()
    seeds = 8 if args.quick else args.seeds
    n = int(DURATION_S * FS)
    phi_all = np.random.default_rng(0).normal(size=(4, 2))
    estimators = ("SSI-cov (1 period)", "SSI-cov (1/2 period)", "pLSCF")
    print(f"{seeds} seeds x {DURATION_S:g} s at {FS:g} Hz, 4 outputs; frequency error in Au-law σ (RMS, mean), "
          f"damping error RMS (relative)")
    for name, modes in CASES.items():
        phi = phi_all[:, : len(modes)]
        err: dict[str, list[float]] = {e: [] for e in estimators}
        zerr: dict[str, list[float]] = {e: [] for e in estimators}
        for seed in range(seeds):
            y = simulate(modes, phi, seed, n)
            found: dict[str, list[tuple[float, float]]] = {"pLSCF": []}
            for label, periods in (("SSI-cov (1 period)", 1.0), ("SSI-cov (1/2 period)", 0.5)):
                r = ssi_cov((y,), FS, (0.3, 4.0), modes[0][0], SsiConfig(periods=periods), expected=modes)
                found[label] = [(m.frequency_hz, m.damping_ratio) for m in r.modes]
            p = plscf((y,), FS, (0.3, 4.0), modes)[-1]
            macs = mac_matrix(phi.T, p.shapes)  # (modes, poles)
            for label, est in found.items():
                for i, (f, z) in enumerate(modes):
                    if label == "pLSCF":
                        est = [(a, b) for a, b, m in zip(p.frequency, p.damping, macs[i], strict=True) if m >= 0.9]
                    if not est:
                        continue
                    fe, ze = min(est, key=lambda e: abs(e[0] - f))
                    if abs(fe / f - 1) > 0.1:
                        continue
                    err[label].append((fe / f - 1) / np.sqrt(z / (2 * np.pi * f * DURATION_S)))
                    zerr[label].append(ze / z - 1)
        print(f"--- {name}")
        for label in estimators:
            e, ze = np.array(err[label]), np.array(zerr[label])
            total = seeds * len(modes)
            print(f"  {label:22s} f error {np.sqrt(np.mean(e * e)):.2f} σ RMS (mean {e.mean():+.2f} σ, "
                  f"{e.size} of {total} found); damping RMS {np.sqrt(np.mean(ze * ze)):.3f}")


if __name__ == "__main__":
    main()
