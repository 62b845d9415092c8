"""Spectral abscissa and H∞ norm of a stable LTI system x' = A x + E w, z = C x (D = 0).

* Abscissa: α(A) = max Re λ(A) (1/s); A is Hurwitz iff α(A) < 0.
* Frequency response: G(jω) = C (jωI − A)⁻¹ E, σ̄(ω) its largest singular value;
  ‖G‖∞ = sup_ω σ̄(ω) for Hurwitz A.
* Hamiltonian test (Boyd, Balakrishnan, Kabamba 1989): for γ > 0 and Hurwitz A,
  ‖G‖∞ ≥ γ iff
        H(γ) = [[A,      E Eᵀ / γ²],
                [−CᵀC,   −Aᵀ      ]]
  has an eigenvalue on the imaginary axis. `hinf_bisection` bisects on γ with it.
* Quadratically convergent level-set iteration (Boyd–Balakrishnan 1990, Bruinsma–
  Steinbuch 1990), `hinf_bbk`: from a lower bound γ_lb, take γ = (1 + 2·rtol) γ_lb; if H(γ)
  has no imaginary eigenvalue, ‖G‖∞ ∈ [γ_lb, γ]; else its imaginary eigenvalues jω_1 <
  … < jω_k bound the intervals where σ̄ > γ, and σ̄ at their midpoints raises γ_lb.
* `hinf_sweep`: a dense frequency grid refined by a bounded scalar optimiser (a lower
  bound; a cross-check of the two above).

Uses numpy and scipy only.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar


def abscissa(A: np.ndarray) -> float:
    """max Re λ(A) (1/s)."""
    return float(np.linalg.eigvals(A).real.max())


def sigma_max(A: np.ndarray, E: np.ndarray, C: np.ndarray, w: float) -> float:
    """σ̄(C (jωI − A)⁻¹ E) at ω = `w` (rad/s)."""
    G = C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, E)
    return float(np.linalg.svd(G, compute_uv=False)[0])


def hinf_sweep(A: np.ndarray, E: np.ndarray, C: np.ndarray, points: int = 600) -> float:
    """A lower bound of ‖G‖∞: σ̄ on 0, |Im λ(A)| and a log grid two decades beyond the
    eigenvalue moduli, the five largest refined by a bounded scalar search."""
    lam = np.linalg.eigvals(A)
    mods = np.abs(lam[np.abs(lam) > 0])
    grid = np.unique(np.concatenate(
        [[0.0], np.abs(lam.imag), np.logspace(np.log10(mods.min() / 100), np.log10(mods.max() * 100), points)]))
    vals = np.array([sigma_max(A, E, C, w) for w in grid])
    best = float(vals.max())
    for k in np.argsort(vals)[-5:]:
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        if hi > lo:
            r = minimize_scalar(lambda w: -sigma_max(A, E, C, w), bounds=(lo, hi), method="bounded",
                                options={"xatol": 1e-10 * max(hi, 1.0)})
            best = max(best, float(-r.fun))
    return best


def _hamiltonian(A: np.ndarray, E: np.ndarray, C: np.ndarray, gamma: float) -> np.ndarray:
    return np.block([[A, E @ E.T / gamma**2], [-C.T @ C, -A.T]])


def imaginary_eigs(A: np.ndarray, E: np.ndarray, C: np.ndarray, gamma: float) -> np.ndarray:
    """The frequencies ω ≥ 0 (rad/s) where H(γ) has an eigenvalue jω, sorted; an eigenvalue
    counts as imaginary when |Re λ| < 1e-10 · max |H_ij|."""
    H = _hamiltonian(A, E, C, gamma)
    ev = np.linalg.eigvals(H)
    on_axis = np.abs(ev.real) < 1e-10 * np.abs(H).max()
    return np.sort(np.abs(ev[on_axis].imag))


def has_imaginary_eig(A: np.ndarray, E: np.ndarray, C: np.ndarray, gamma: float) -> bool:
    """True iff ‖G‖∞ ≥ γ (for Hurwitz A), by the Hamiltonian test."""
    return imaginary_eigs(A, E, C, gamma).size > 0


def hinf_bisection(A: np.ndarray, E: np.ndarray, C: np.ndarray, lower: float, rtol: float = 1e-9) -> float:
    """‖G‖∞ by bisection on the Hamiltonian test from a lower bound `lower` > 0; returns the
    upper end of the final bracket (relative width ≤ `rtol`)."""
    lo, hi = lower, 2.0 * lower
    while has_imaginary_eig(A, E, C, hi):
        lo, hi = hi, 2.0 * hi
    for _ in range(100):
        if hi - lo <= rtol * hi:
            break
        mid = 0.5 * (lo + hi)
        if has_imaginary_eig(A, E, C, mid):
            lo = mid
        else:
            hi = mid
    return hi


def hinf_bbk(A: np.ndarray, E: np.ndarray, C: np.ndarray, rtol: float = 1e-7, max_iter: int = 50) -> tuple[float, float]:
    """‖G‖∞ of a Hurwitz A by the level-set iteration: returns (lower, upper) with
    upper = (1 + 2·rtol)·lower and no imaginary eigenvalue of H(upper).

    Starts from σ̄ at ω = 0 and at |λ| of the eight least damped eigenvalues of A.
    Stops early (returning the bracket it has) when an iteration finds imaginary
    eigenvalues but cannot raise the lower bound, which happens only when γ is within
    rounding of the norm."""
    lam = np.linalg.eigvals(A)
    damping = np.abs(lam.real) / np.maximum(np.abs(lam), 1e-300)
    starts = [0.0] + [float(abs(lam[k])) for k in np.argsort(damping)[:8]]
    lower = max(sigma_max(A, E, C, w) for w in starts)
    if lower <= 0.0:
        return 0.0, 0.0
    for _ in range(max_iter):
        upper = (1.0 + 2.0 * rtol) * lower
        w = imaginary_eigs(A, E, C, upper)
        if w.size == 0:
            return lower, upper
        probes = list(w) if w.size == 1 else list(0.5 * (w[:-1] + w[1:]))
        best = max(sigma_max(A, E, C, x) for x in probes)
        if best <= lower:
            return lower, upper
        lower = best
    return lower, (1.0 + 2.0 * rtol) * lower
