"""Photometric models of the lunar regolith, vectorised over geometry.

Every model takes the cosines of the incidence angle (``mu0``), emission angle (``mu``) and phase angle
(``cos_g``) relative to the local surface, and returns the radiance factor I/F (dimensionless; 1 for a
perfect Lambert surface lit at normal incidence). Pixels facing away from the sun or viewer return 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EPS = 1e-6


@dataclass(frozen=True)
class HapkeParams:
    """Hapke (2002 H-function, 1984 roughness) parameters; defaults are typical of lunar mare regolith."""

    w: float = 0.28             # single-scattering albedo
    b: float = 0.30             # Henyey-Greenstein lobe width (0 = isotropic, 1 = a spike)
    c: float = 0.40             # backscatter weight: > 0 favours the lobe peaking at zero phase
    b0: float = 1.0             # shadow-hiding opposition surge amplitude
    h: float = 0.06             # opposition surge angular width
    theta_bar_deg: float = 20.0  # macroscopic roughness (mean slope angle of unresolved facets)

    def __post_init__(self) -> None:
        if not 0 < self.w < 1:
            raise ValueError(f"HapkeParams.w must be in (0, 1), got {self.w}")
        if not 0 <= self.b < 1 or not -1 <= self.c <= 1:
            raise ValueError(f"HapkeParams: need 0 <= b < 1 and -1 <= c <= 1, got b={self.b}, c={self.c}")
        if self.b0 < 0 or self.h <= 0 or not 0 <= self.theta_bar_deg < 60:
            raise ValueError("HapkeParams: need b0 >= 0, h > 0, 0 <= theta_bar_deg < 60")


def lambert(mu0: np.ndarray, mu: np.ndarray, cos_g: np.ndarray, albedo: float = 1.0) -> np.ndarray:
    """Lambertian I/F = albedo * mu0 (independent of the view)."""
    return albedo * np.clip(mu0, 0.0, None) * (np.asarray(mu) > 0)


def lunar_lambert(mu0: np.ndarray, mu: np.ndarray, cos_g: np.ndarray, albedo: float = 0.12) -> np.ndarray:
    """McEwen's Lunar-Lambert I/F = albedo * (2 L mu0 / (mu0 + mu) + (1 - L) mu0), L(g) from McEwen (1991)."""
    mu0, mu = np.clip(mu0, 0.0, None), np.clip(mu, 0.0, None)
    g = np.degrees(np.arccos(np.clip(cos_g, -1.0, 1.0)))
    weight = 1.0 - 0.019 * g + 2.42e-4 * g ** 2 - 1.46e-6 * g ** 3
    out = albedo * (2.0 * weight * mu0 / np.maximum(mu0 + mu, _EPS) + (1.0 - weight) * mu0)
    return np.where((mu0 > 0) & (mu > 0), out, 0.0)


def hg2(cos_g: np.ndarray, b: float, c: float) -> np.ndarray:
    """Two-lobe Henyey-Greenstein phase function of the phase angle g (normalised to 1 over the sphere / 4 pi)."""
    one_b2 = 1.0 - b * b
    back = one_b2 / (1.0 - 2.0 * b * cos_g + b * b) ** 1.5    # peaks at g = 0
    forward = one_b2 / (1.0 + 2.0 * b * cos_g + b * b) ** 1.5
    return 0.5 * (1.0 + c) * back + 0.5 * (1.0 - c) * forward


def chandrasekhar_h(x: np.ndarray, w: float) -> np.ndarray:
    """Hapke's (2002) approximation of the Chandrasekhar H-function for isotropic scatterers."""
    gamma = float(np.sqrt(1.0 - w))   # python floats keep float32 arrays float32
    r0 = (1.0 - gamma) / (1.0 + gamma)
    x = np.maximum(x, _EPS)
    return 1.0 / (1.0 - w * x * (r0 + 0.5 * (1.0 - 2.0 * r0 * x) * np.log((1.0 + x) / x)))


def hapke(mu0: np.ndarray, mu: np.ndarray, cos_g: np.ndarray, params: HapkeParams = HapkeParams()) -> np.ndarray:
    """Hapke I/F with isotropic multiple scattering, shadow-hiding opposition effect and macroscopic roughness.

    I/F = pi * w/(4 pi) * mu0e/(mu0e + mue) * [(1 + B(g)) P(g) + H(mu0e) H(mue) - 1] * S(i, e, g),
    with the effective cosines mu0e, mue and the shadowing function S of Hapke (1984); theta_bar = 0 gives the
    smooth-surface model.
    """
    dtype = np.result_type(mu0, mu, cos_g, np.float32)     # float32 inputs stay float32 (speed)
    mu0, mu, cos_g = np.broadcast_arrays(*(np.asarray(a, dtype=dtype) for a in (mu0, mu, cos_g)))
    valid = (mu0 > 0) & (mu > 0)
    mu0c, muc = np.clip(mu0, _EPS, 1.0), np.clip(mu, _EPS, 1.0)
    cos_g = np.clip(cos_g, -1.0, 1.0)
    if params.theta_bar_deg > 0:
        mu0e, mue, shadowing = _roughness(mu0c, muc, cos_g, np.radians(params.theta_bar_deg))
    else:
        mu0e, mue, shadowing = mu0c, muc, 1.0
    tan_half_g = np.sqrt(np.clip((1.0 - cos_g) / (1.0 + cos_g), 0.0, None))
    surge = params.b0 / (1.0 + tan_half_g / params.h)
    multiple = chandrasekhar_h(mu0e, params.w) * chandrasekhar_h(mue, params.w) - 1.0
    r = np.float32(0.25 * params.w) * mu0e / (mu0e + mue) * ((1.0 + surge) * hg2(cos_g, params.b, params.c) + multiple)
    return np.where(valid, r * shadowing, 0.0)


def _roughness(mu0: np.ndarray, mu: np.ndarray, cos_g: np.ndarray, theta_bar: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hapke (1984) effective cosines and shadowing function for mean facet slope ``theta_bar`` (rad)."""
    tan_t = float(np.tan(theta_bar))
    chi = float(1.0 / np.sqrt(1.0 + np.pi * tan_t ** 2))
    sin_i, sin_e = np.sqrt(1.0 - mu0 ** 2), np.sqrt(1.0 - mu ** 2)
    denom = sin_i * sin_e
    cos_psi = np.clip(np.where(denom > _EPS, (cos_g - mu0 * mu) / np.maximum(denom, _EPS), 1.0), -1.0, 1.0)
    psi = np.arccos(cos_psi)                           # azimuth between the incidence and emission planes
    sin2_half = 0.5 * (1.0 - cos_psi)                  # sin^2(psi / 2), tan(psi / 2) without more trig calls
    f = np.exp(-2.0 * np.sqrt(sin2_half / np.maximum(1.0 - sin2_half, _EPS)))

    tan_i = np.maximum(sin_i / mu0, _EPS)
    tan_e = np.maximum(sin_e / mu, _EPS)
    e1_i, e1_e = np.exp(-2.0 / (np.pi * tan_t * tan_i)), np.exp(-2.0 / (np.pi * tan_t * tan_e))
    e2_i = np.exp(-1.0 / (np.pi * tan_t ** 2 * tan_i ** 2))
    e2_e = np.exp(-1.0 / (np.pi * tan_t ** 2 * tan_e ** 2))
    eta_i = chi * (mu0 + sin_i * tan_t * e2_i / (2.0 - e1_i))
    eta_e = chi * (mu + sin_e * tan_t * e2_e / (2.0 - e1_e))

    i_le_e = mu0 >= mu      # incidence angle <= emission angle
    d1 = 2.0 - e1_e - psi / np.pi * e1_i
    d2 = 2.0 - e1_i - psi / np.pi * e1_e
    mu0e = chi * (mu0 + sin_i * tan_t * np.where(i_le_e, (cos_psi * e2_e + sin2_half * e2_i) / d1,
                                                 (e2_i - sin2_half * e2_e) / d2))
    mue = chi * (mu + sin_e * tan_t * np.where(i_le_e, (e2_e - sin2_half * e2_i) / d1,
                                               (cos_psi * e2_i + sin2_half * e2_e) / d2))
    tail = np.where(i_le_e, mu0 / eta_i, mu / eta_e)
    shadowing = mue / eta_e * mu0 / eta_i * chi / (1.0 - f + f * chi * tail)
    return mu0e, mue, shadowing


MODELS = {"hapke": hapke, "lambert": lambert, "lunar_lambert": lunar_lambert}


def reflectance(model: str, mu0: np.ndarray, mu: np.ndarray, cos_g: np.ndarray,
                params: HapkeParams | None = None) -> np.ndarray:
    """Dispatch to a model by name ("hapke", "lambert" or "lunar_lambert"); ``params`` is used by Hapke only."""
    if model not in MODELS:
        raise ValueError(f"model must be one of {sorted(MODELS)}, got {model!r}")
    if model == "hapke":
        return hapke(mu0, mu, cos_g, params or HapkeParams())
    return MODELS[model](mu0, mu, cos_g)
