"""Poly-reference least-squares complex frequency-domain estimator (pLSCF, "PolyMAX", Peeters et al. 2004) on the
output half-spectra: the second identification family next to SSI-cov (core/oma/ssi.py), on the same window.

The positive-lag output correlations R_k (the ones SSI-cov sums) are weighted by an exponential window
w_k = exp(−β k Δt) and transformed: S⁺(ω) = R_0/2 + Σ_k w_k R_k Ω^k with Ω = exp(−iωΔt). A right matrix-fraction
model S⁺ = B(Ω) A(Ω)⁻¹ with matrix polynomials of order p is fitted by linear least squares (reduced normal
equations, A's highest coefficient = I); the poles are the roots of det A(Ω) (a block companion matrix), and the
window's β is taken off their decay rates, which it raised by exactly β. Shapes at one set of poles follow from
the residues by linear least squares (LSFD). Heavily damped, overlapping modes give clearer stabilisation in
this family than in time-domain subspace methods; where the two agree, two estimators confirm a mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .ssi import Poles

WINDOW_END = 0.01  # the exponential window's value at the last lag
DIRECT_LAGS = 256  # up to this many lags the correlations are summed directly (cheaper than the FFT)


@dataclass(frozen=True)
class PlscfConfig:
    """Lags, lines and polynomial orders; the defaults need no per-window tuning."""

    decay_times: float = 4.0  # lags span this many decay times 1/(2π ζ f) of the least damped expected mode
    max_lags_fraction: float = 0.1  # ... but at most this share of the shortest segment
    lines: int = 400  # spectral lines over the fitted band
    max_order: int = 12  # highest polynomial order p (p x channels poles)
    min_order: int = 2

    def validate(self) -> None:
        """Raise ConfigError naming the first value that cannot work."""
        if not self.decay_times > 0 or not 0 < self.max_lags_fraction < 1:
            raise ConfigError("plscf: decay_times must be > 0 and max_lags_fraction in (0, 1)")
        if self.lines < 16 or self.min_order < 1 or self.max_order < self.min_order:
            raise ConfigError("plscf: lines must be >= 16 and 1 <= min_order <= max_order")


def correlations(segments: tuple[np.ndarray, ...], lags: int) -> np.ndarray:
    """Unbiased output correlations R_k = E[y_{t+k} y_tᵀ], k = 0..lags−1, (lags, nch, nch), from gap-free
    segments (products never span two segments): direct lag products for few lags, else the FFT of each
    zero-padded segment."""
    nch = segments[0].shape[1]
    acc = np.zeros((lags, nch, nch))
    count = np.zeros(lags)
    for y in segments:
        n = y.shape[0]
        if n < 2:
            continue
        if lags <= DIRECT_LAGS:
            for k in range(min(lags, n)):
                acc[k] += y[k:].T @ y[: n - k]
                count[k] += n - k
            continue
        nfft = 1 << int(np.ceil(np.log2(n + lags)))
        spec = np.fft.rfft(y, nfft, axis=0)  # (nf, nch)
        cross = np.fft.irfft(spec[:, :, None] * np.conj(spec[:, None, :]), nfft, axis=0)[:lags]
        acc += cross
        count += np.clip(n - np.arange(lags), 0, None)
    return np.asarray(acc / np.maximum(count, 1)[:, None, None])


def half_spectra(cov: np.ndarray, fs: float, freq_hz: np.ndarray, beta: float) -> np.ndarray:
    """S⁺(f) (nf, nch, nch) of exponentially windowed correlations (decay rate beta, 1/s)."""
    k = np.arange(cov.shape[0])
    w = np.exp(-beta * k / fs)
    w[0] = 0.5
    basis = np.exp(-2j * np.pi * np.outer(freq_hz, k) / fs) * w  # (nf, lags)
    return np.asarray(np.einsum("fk,kij->fij", basis, cov))


def _normal_blocks(s: np.ndarray, omega: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R (p+1, p+1), S (outputs, p+1, m(p+1)) and Σ_o T_o (m(p+1), m(p+1)) of the unweighted LS problem of every
    output o: ε_o(f) = x(f) β_o + Y_o(f) α, x = [Ω⁰ … Ωᵖ], Y_o = −x ⊗ S⁺_o (columns: power r, then reference
    j). Block (r, s) of each depends on s − r only (Ω^{−r} Ω^s on the unit circle), so all follow from the
    moments Σ_f Ω_f^d X(f), d = −p..p, of X = 1, S⁺ and S⁺ᴴS⁺."""
    nf, n_out, m = s.shape
    d = np.arange(-p, p + 1)
    pw = omega[None, :] ** d[:, None]  # (2p+1, nf)
    lag = np.subtract.outer(np.arange(p + 1), np.arange(p + 1)) * -1 + p  # index of s − r
    r = np.real(pw.sum(axis=1))[lag]
    u = np.real(pw @ s.reshape(nf, n_out * m)).reshape(2 * p + 1, n_out, m)  # Re Σ_f Ω^d S⁺_oj
    sm = -u[lag].transpose(2, 0, 1, 3).reshape(n_out, p + 1, (p + 1) * m)
    gram = np.einsum("foi,foj->fij", np.conj(s), s).reshape(nf, m * m)
    q = np.real(pw @ gram).reshape(2 * p + 1, m, m)
    t = q[lag].transpose(0, 2, 1, 3).reshape((p + 1) * m, (p + 1) * m)
    return r, sm, t


def plscf_poles(s: np.ndarray, freq_hz: np.ndarray, fs: float, beta: float, orders: range) -> list[Poles]:
    """Poles (continuous time, β removed) and mode shapes at each polynomial order p in `orders` (`Poles.order`
    is p x channels, the number of states, as in SSI).

    A pole Ω_r with A(Ω_r) v = 0 (v from the block companion's eigenvector) gives the residue's output side
    B(Ω_r) v: the mode shape in the output channels, with B's coefficients β_o = −R⁻¹ S_o [α; I]."""
    m = s.shape[2]
    omega = np.exp(-2j * np.pi * freq_hz / fs)
    r, sm, t = _normal_blocks(s, omega, max(orders))
    out = []
    for p in orders:
        c = m * (p + 1)
        rinv = np.linalg.inv(r[: p + 1, : p + 1])
        sp = sm[:, : p + 1, :c]
        rsp = rinv[None] @ sp  # (outputs, p+1, c)
        mm = t[:c, :c] - sp.reshape(-1, c).T @ rsp.reshape(-1, c)
        try:
            alpha = np.vstack([-np.linalg.solve(mm[: m * p, : m * p], mm[: m * p, m * p:]), np.eye(m)])
        except np.linalg.LinAlgError:
            continue
        comp = np.zeros((m * p, m * p))
        comp[: m * (p - 1), m:] = np.eye(m * (p - 1))
        comp[m * (p - 1):] = -alpha[: m * p].reshape(p, m, m).transpose(1, 0, 2).reshape(m, p * m)
        root, vec = np.linalg.eig(comp)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            lam = -np.log(root.astype(complex)) * fs + beta
        keep = np.isfinite(lam) & (lam.imag > 0)
        coef = -(rsp @ alpha) @ vec[:m, keep]  # (outputs, p+1, k): β_o,r v per kept pole
        powers = root[keep][None, :] ** np.arange(p + 1)[:, None]  # (p+1, k)
        shapes = np.sum(coef * powers[None], axis=1).T  # (k, outputs)
        lam = lam[keep]
        w = np.abs(lam)
        out.append(Poles(order=p * m, frequency=w / (2 * np.pi), damping=-lam.real / w, shapes=shapes))
    return out


def plscf(segments: tuple[np.ndarray, ...], fs: float, band_hz: tuple[float, float],
          expected: tuple[tuple[float, float], ...], cfg: PlscfConfig = PlscfConfig()) -> list[Poles]:
    """Poles per polynomial order of the output half-spectra of `segments` over `band_hz`; the lags (and so the
    window) from the least damped expected mode (frequency Hz, damping ratio)."""
    cfg.validate()
    tau = max((1.0 / (2 * np.pi * max(z, 0.005) * f) for f, z in expected if f > 0), default=10.0 / band_hz[0])
    shortest = min(seg.shape[0] for seg in segments)
    lags = int(max(16, min(cfg.decay_times * tau * fs, cfg.max_lags_fraction * shortest)))
    beta = float(np.log(1.0 / WINDOW_END) * fs / lags)
    cov = correlations(segments, lags)
    freq = np.linspace(band_hz[0], band_hz[1], cfg.lines)
    s = half_spectra(cov, fs, freq, beta)
    return plscf_poles(s, freq, fs, beta, range(cfg.min_order, cfg.max_order + 1))

