"""Optics of a smooth dielectric interface (water): reflection, Snell refraction, Fresnel, and the
spherical-Gaussian (SG) glossy lobe with its sigma-point rule (ClimateNeRF supp. §1.1).

Sign conventions (pbrt's): `dirs` travel toward the surface; `normals` are unit and point to the
side the normal's medium calls "outside" (for water: into the air). `eta` is always the ratio of
the index on the far side of the interface to the index on the ray's side, n_t / n_i.
Arrays are float32 (N, 3) unless stated; every function is pure and vectorised.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Below this |cos| the direction is treated as tangent to the surface (grazing incidence).
GRAZING_COS = 1e-7
# Lobes sharper than this are numerically a mirror: exp(-lam * (1 - cos)) underflows in float64
# for any representable angle long before, and the sigma-point spread is below float32 ULP.
MIRROR_SHARPNESS = 1e12


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...k,...k->...", a, b)


def normalize(v: np.ndarray) -> np.ndarray:
    """Unit vectors along v (..., 3); a zero vector stays zero (no NaN)."""
    n = np.sqrt(_dot(v, v))[..., None]
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for (..., 3) arrays (np.cross without its axis bookkeeping, which dominates for
    many short vectors)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def reflect(dirs: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Mirror reflection r = d - 2 (d.n) n of incoming `dirs` about unit `normals` (either side).

    dirs, normals: (N, 3) unit -> (N, 3) unit (exactly, up to rounding).
    """
    return (dirs - 2.0 * _dot(dirs, normals)[..., None] * normals).astype(np.float32)


def refract(dirs: np.ndarray, normals: np.ndarray, eta: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Snell refraction of incoming unit `dirs` at a surface with unit `normals`.

    The normal may face either way; it is flipped to face the incoming ray, so `eta` = n_t / n_i
    is the index ratio from the ray's side to the far side (air -> water: 1.33; water -> air:
    1 / 1.33). Vector form of n_i sin(theta_i) = n_t sin(theta_t):
        t = d / eta + (cos_i / eta - cos_t) n,   cos_t = sqrt(1 - (1 - cos_i^2) / eta^2).
    -> (dirs_t (N, 3) unit, tir (N,) bool). Under total internal reflection (sin_t >= 1) there is
    no transmitted ray: `tir` is True and dirs_t holds the mirror direction instead (finite, so a
    caller that ignores the flag gets no NaN).
    """
    d = np.asarray(dirs, np.float64)
    n = np.asarray(normals, np.float64)
    eta = np.asarray(eta, np.float64)
    cos_i = -_dot(d, n)
    # Potentially flip the interface orientation: the formula wants the normal facing the ray.
    flip = cos_i < 0
    n = np.where(flip[..., None], -n, n)
    cos_i = np.abs(cos_i)
    cos_i = np.minimum(cos_i, 1.0)
    # cos_t^2 = 1 - sin_i^2 / eta^2, written so that eta = 1 gives cos_t = cos_i exactly
    cos2_t = (eta * eta - 1.0 + cos_i * cos_i) / (eta * eta)
    tir = cos2_t < 0.0  # total internal reflection: no transmitted direction exists
    cos_t = np.sqrt(np.maximum(cos2_t, 0.0))
    t = d / eta[..., None] + (cos_i / eta - cos_t)[..., None] * n
    r = d + 2.0 * cos_i[..., None] * n
    out = np.where(tir[..., None], r, t)
    return normalize(out).astype(np.float32), tir


def fresnel_dielectric_sp(cos_i: np.ndarray, eta: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact s- and p-polarised reflectance (Rs, Rp) of a smooth dielectric interface.

    cos_i: (N,) cosine between the reversed incoming ray and the normal; positive when the ray
    arrives from the side the normal points to (the medium of index n_i), negative from the far
    side. eta: n_t / n_i for rays arriving on the normal's side (water seen from air: 1.33).

    The cosine form of Fresnel's equations:
        r_s = (cos_i - eta cos_t) / (cos_i + eta cos_t),  r_p = (eta cos_i - cos_t) / (eta cos_i + cos_t)
    is algebraically the sin/tan form of ClimateNeRF supp. Eq. 15, r_s = -sin(ti - tt)/sin(ti + tt),
    r_p = tan(ti - tt)/tan(ti + tt), without its 0/0 at normal incidence (ti = tt = 0): there it
    gives ((eta - 1)/(eta + 1))^2 directly. Grazing incidence (cos_i = 0) gives 1; total internal
    reflection gives exactly 1. -> (Rs (N,), Rp (N,)) float64 in [0, 1].
    """
    cos_i = np.clip(np.asarray(cos_i, np.float64), -1.0, 1.0)
    eta = np.broadcast_to(np.asarray(eta, np.float64), cos_i.shape)
    # Potentially flip interface orientation: a ray from the far side sees 1 / eta.
    eta = np.where(cos_i < 0, 1.0 / eta, eta)
    cos_i = np.abs(cos_i)
    # cos_t^2 = 1 - sin_i^2 / eta^2, written so that eta = 1 gives cos_t = cos_i exactly
    cos2_t = (eta * eta - 1.0 + cos_i * cos_i) / (eta * eta)
    tir = cos2_t < 0.0  # total internal reflection (at the critical angle itself R = 1 anyway)
    cos_t = np.sqrt(np.maximum(cos2_t, 0.0))
    num_s, den_s = cos_i - eta * cos_t, cos_i + eta * cos_t
    num_p, den_p = eta * cos_i - cos_t, eta * cos_i + cos_t
    # Both denominators vanish only when cos_i = cos_t = 0: grazing incidence on an index-matched
    # interface (eta = 1), i.e. no interface at all, which reflects nothing.
    rs = np.divide(num_s, den_s, out=np.zeros_like(num_s), where=den_s > 0)
    rp = np.divide(num_p, den_p, out=np.zeros_like(num_p), where=den_p > 0)
    Rs = np.where(tir, 1.0, rs * rs)
    Rp = np.where(tir, 1.0, rp * rp)
    return np.clip(Rs, 0.0, 1.0), np.clip(Rp, 0.0, 1.0)


def fresnel_dielectric(cos_i: np.ndarray, eta: float | np.ndarray) -> np.ndarray:
    """Unpolarised reflectance R = (Rs + Rp) / 2 (ClimateNeRF supp. Eq. 15); see
    `fresnel_dielectric_sp` for the arguments. -> (N,) float64 in [0, 1]."""
    rs, rp = fresnel_dielectric_sp(cos_i, eta)
    return 0.5 * (rs + rp)


def schlick_fresnel(cos_theta: np.ndarray, f0: float) -> np.ndarray:
    """Schlick's approximation of unpolarised Fresnel reflectance, f0 + (1 - f0)(1 - cos)^5, with
    cos_theta clamped into [0, 1]; f0 is the reflectance at normal incidence, ((n - 1)/(n + 1))^2.
    Within 0.01 of `fresnel_dielectric` for water seen from air up to ~70 degrees; used where a
    rough film's lobe is approximate anyway (wet streets)."""
    c = np.clip(cos_theta, 0.0, 1.0)
    return f0 + (1.0 - f0) * (1.0 - c) ** 5


def fresnel_sin_tan(theta_i: np.ndarray, eta: float) -> np.ndarray:
    """Reference: ClimateNeRF supp. Eq. 15 literally, R = 1/2 [sin^2(ti - tt)/sin^2(ti + tt) +
    tan^2(ti - tt)/tan^2(ti + tt)], for 0 < theta_i < pi/2 away from the critical angle (it is
    0/0 at normal incidence and undefined beyond the critical angle). float64."""
    ti = np.asarray(theta_i, np.float64)
    tt = np.arcsin(np.sin(ti) / eta)
    return 0.5 * (np.sin(ti - tt) ** 2 / np.sin(ti + tt) ** 2 + np.tan(ti - tt) ** 2 / np.tan(ti + tt) ** 2)


# --- the spherical-Gaussian lobe --------------------------------------------------------------
def sg_lobe(v: np.ndarray, mu: np.ndarray, sharpness: float) -> np.ndarray:
    """G(v; mu, lam) = exp(lam (v.mu - 1)) (ClimateNeRF supp. Eq. 13). v, mu: (..., 3) unit."""
    return np.exp(sharpness * (np.clip(_dot(v, mu), -1.0, 1.0) - 1.0))


def sg_moments(sharpness: float) -> tuple[float, float]:
    """E[u], E[u^2] of u = 1 - v.mu for v distributed on the sphere as the normalised SG lobe.

    With lam = sharpness, u has density lam e^{-lam u} / (1 - e^{-2 lam}) on [0, 2], so
    E[u] = 1/lam - 2 / (e^{2 lam} - 1), E[u^2] = (2/lam^2 - e^{-2 lam}(4 + 4/lam + 2/lam^2)) /
    (1 - e^{-2 lam}). Stable for large lam (the exponentials underflow to 0 harmlessly) and for
    small lam (series: E[u] -> 1, E[u^2] -> 4/3, the uniform sphere).
    """
    lam = float(sharpness)
    if lam < 1e-4:  # near-uniform lobe: second-order series in lam
        return 1.0 - lam / 3.0, 4.0 / 3.0 - 2.0 * lam / 3.0
    e = np.exp(-2.0 * lam)
    z = -np.expm1(-2.0 * lam)  # 1 - e^{-2 lam}, exact for small lam
    m1 = 1.0 / lam - 2.0 * e / z
    m2 = (2.0 / lam**2 - e * (4.0 + 4.0 / lam + 2.0 / lam**2)) / z
    return float(m1), float(m2)


def sigma_point_rule(sharpness: float) -> tuple[float, np.ndarray]:
    """The 5-point rule for the SG lobe: spread angle theta and weights (5,) (centre first).

    ClimateNeRF supp. Eq. 14 integrates the lobe with its centre and four directions at an angle
    theta around it. Here theta and the weights are fixed by the lobe itself, not by hand: the
    rule reproduces the lobe's first two moments of u = 1 - cos(angle to the centre),
        4 w (1 - cos theta) = E[u],   4 w (1 - cos theta)^2 = E[u^2],   w0 = 1 - 4 w,
    so 1 - cos theta = E[u^2] / E[u], w = E[u]^2 / (4 E[u^2]). Sharp lobes (lam >> 1) give
    theta ~ 2 / sqrt(lam), w0 = 1/2, w = 1/8; a uniform lobe gives w = 3/16. lam = inf: a mirror.
    """
    if not np.isfinite(sharpness) or sharpness >= MIRROR_SHARPNESS:
        return 0.0, np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    m1, m2 = sg_moments(sharpness)
    one_minus_cos = min(m2 / m1, 2.0)
    w = m1 * m1 / (4.0 * m2)
    theta = float(np.arccos(1.0 - one_minus_cos))
    return theta, np.array([1.0 - 4.0 * w, w, w, w, w])


def lobe_frame(mu: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (t1, t2) of each lobe centre mu (N, 3): t1 horizontal (perpendicular to
    `up` (3,)), t2 = mu x t1 in the vertical plane through mu. A lobe pointing straight along up
    (no horizontal tangent) takes any perpendicular."""
    up = np.asarray(up, np.float32)
    t1 = cross(np.broadcast_to(up, mu.shape), mu)
    n = np.sqrt(_dot(t1, t1))[..., None]
    degenerate = n[..., 0] <= 1e-6
    if degenerate.any():
        # mu parallel to up: the horizontal tangent is undefined; use the world x axis instead.
        alt_axis = np.array([1.0, 0.0, 0.0], np.float32) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0], np.float32)
        t1[degenerate] = cross(np.broadcast_to(alt_axis, mu[degenerate].shape), mu[degenerate])
    t1 = normalize(t1)
    t2 = cross(mu, t1)  # unit: mu and t1 are orthonormal
    return t1.astype(np.float32), t2.astype(np.float32)


def fold_above(dirs: np.ndarray, plane_normal: np.ndarray) -> np.ndarray:
    """Directions that would go below the water plane (d.n < 0) reflected back above it about
    the plane: d - 2 (d.n) n. The lobe's mass below the surface is light that would re-enter the
    water; folding it up is the single-bounce stand-in. dirs (..., 3), plane_normal (3,)."""
    n = np.asarray(plane_normal, np.float32)
    dn = dirs @ n
    below = dn < 0
    if not below.any():
        return dirs
    out = dirs.copy()
    out[below] = dirs[below] - 2.0 * dn[below][..., None] * n
    return out


def sigma_point_dirs(mu: np.ndarray, sharpness: float, plane_normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 5 sigma-point directions of SG lobes centred on unit mu (N, 3) (ClimateNeRF supp.
    Eq. 14): the centre and four at angle theta along the lobe frame's tangents, folded above the
    water plane (`fold_above`). -> (dirs (N, 5, 3) unit float32, weights (5,) summing to 1)."""
    theta, w = sigma_point_rule(sharpness)
    mu = np.asarray(mu, np.float32)
    if theta == 0.0:
        d = np.repeat(mu[:, None, :], 5, axis=1)
        return fold_above(d, plane_normal), w
    t1, t2 = lobe_frame(mu, plane_normal)
    c, s = np.float32(np.cos(theta)), np.float32(np.sin(theta))
    # mu, t1, t2 are orthonormal, so cos(theta) mu +- sin(theta) t is unit without normalising.
    d = np.stack([mu, c * mu + s * t1, c * mu - s * t1, c * mu + s * t2, c * mu - s * t2], axis=1)
    return fold_above(d, plane_normal), w


LOBE_RULES = ("stratified", "climatenerf")
"""How the glossy lobe is integrated: "stratified", equal-mass strata of the lobe (the default,
`lobe_rule`); "climatenerf", its 5 sigma points (`sigma_point_rule`, ClimateNeRF supp. Eq. 14)."""
_GOLDEN_ANGLE = float(np.pi * (3.0 - np.sqrt(5.0)))


@dataclass(frozen=True)
class LobeRule:
    """A quadrature of the SG lobe in its frame (mu, t1, t2 of `lobe_frame`): the centre with
    weight `w0`, then G groups of P side points, group q traced by the ray of parity q of a
    B x B interleave (G = B^2, `weather.flood.water.Interleave`), each with weight `w1`. side
    (G, P, 3) float64: a point's direction is side[q, j] . (mu, t1, t2), folded above the water;
    w0 + G P w1 = 1. P = 0: a mirror (the centre alone). Side point i of the rule (0-based, in
    the order it was built) is side[i % G, i // G]: `grouped` deals them out again."""

    w0: float
    w1: float
    side: np.ndarray

    @property
    def per_parity(self) -> int:
        """P: side points each interleaved ray traces."""
        return int(self.side.shape[1])

    @property
    def groups(self) -> int:
        """G: groups of side points (the parities of the interleave that shares them)."""
        return int(self.side.shape[0])

    @property
    def n_points(self) -> int:
        return 1 + self.groups * self.per_parity

    @property
    def weights(self) -> np.ndarray:
        """(1 + G P,) weights in `lobe_rule_dirs`' order: centre, then group 0's P, group 1's P..."""
        return np.concatenate([[self.w0], np.full(self.groups * self.per_parity, self.w1)])

    def grouped(self, groups: int) -> "LobeRule":
        """The same points and weights dealt into `groups` groups (side point i to group
        i % groups), for a sqrt(groups) x sqrt(groups) interleave; a mirror stays a mirror."""
        g = int(groups)
        if g == self.groups or self.per_parity == 0:
            return self if self.per_parity else LobeRule(self.w0, self.w1, np.zeros((g, 0, 3)))
        pts = self.side.transpose(1, 0, 2).reshape(-1, 3)  # point i = side[i % G, i // G]
        if g < 1 or len(pts) % g:
            raise ValueError(f"lobe_rule: {len(pts)} side points cannot be dealt into {g} equal groups")
        return LobeRule(self.w0, self.w1, np.stack([pts[q::g] for q in range(g)]))


def _sg_u_quantile(q: np.ndarray, sharpness: float) -> np.ndarray:
    """Inverse CDF of u = 1 - cos(angle to the centre) under the normalised SG lobe (`sg_moments`)."""
    return -np.log1p(q * np.expm1(-2.0 * sharpness)) / sharpness


def lobe_rule(sharpness: float, *, points: int = 17, rule: str = "stratified") -> LobeRule:
    """The quadrature of an SG lobe of `sharpness` with `points` = 1 + 4P directions.

    "stratified" (fitted to the lobe itself, not to a scene): the lobe's mass is cut into
    `points` strata of equal mass by u = 1 - cos (its inverse CDF), one point per stratum at the
    stratum's middle quantile, (i + 0.5) / points, turned by the golden angle from the previous
    one (a Fibonacci spiral over the lobe), all with weight 1 / points; the innermost sits on the
    centre. Against 2048-ray Monte Carlo of the same lobe on the street's water (2 views, 1500
    pixels each, lambda = 1000): relative RMSE 0.086-0.105 at 5 points, 0.054-0.060 at 9,
    0.045-0.047 at 13, 0.036-0.041 at 17 (ClimateNeRF's 5 sigma points: 0.114-0.123); at lambda =
    100 13 points give 0.073-0.076, at 10000 0.027. Interleaved over 2 x 2 pixels (each pixel
    traces the centre and one group) the street's demo view gives 0.043 at 17 points, 0.051 at 13;
    over 4 x 4 pixels (16 groups, `LobeRule.grouped`) 0.051 at 17, 0.043 at 33
    (`geoweather bench --only flood`, rows flood/reflection/*). "climatenerf": the 5 sigma points of `sigma_point_rule` (points must be 5).
    A mirror (sharpness inf, or >= MIRROR_SHARPNESS) is the centre alone under either rule."""
    if rule not in LOBE_RULES:
        raise ValueError(f"lobe_rule: unknown rule {rule!r} (one of {', '.join(LOBE_RULES)})")
    k = int(points)
    if k < 1 or (k - 1) % 4:
        raise ValueError(f"lobe_rule: points must be 1 + 4P (1, 5, 9, 13, ...), got {points!r}")
    if rule == "climatenerf" and k != 5:
        raise ValueError(f"lobe_rule: the climatenerf rule has 5 points, got {points!r}")
    if not np.isfinite(sharpness) or sharpness >= MIRROR_SHARPNESS or k == 1:
        return LobeRule(1.0, 0.0, np.zeros((4, 0, 3)))
    if rule == "climatenerf":
        theta, w = sigma_point_rule(sharpness)
        c, sn = np.cos(theta), np.sin(theta)
        side = np.array([[[c, sn, 0.0]], [[c, -sn, 0.0]], [[c, 0.0, sn]], [[c, 0.0, -sn]]])
        return LobeRule(float(w[0]), float(w[1]), side)
    i = np.arange(1, k)
    u = _sg_u_quantile((i + 0.5) / k, float(sharpness))
    ct = np.clip(1.0 - u, -1.0, 1.0)
    st = np.sqrt(np.maximum(1.0 - ct * ct, 0.0))
    phi = i * _GOLDEN_ANGLE
    pts = np.stack([ct, st * np.cos(phi), st * np.sin(phi)], 1)  # (4P, 3), point i - 1
    # point i goes to parity (i - 1) % 4: each ray of a 2 x 2 interleave traces every 4th
    # stratum, so each sees the whole range of the lobe's radii (`LobeRule.grouped` deals them
    # into other block sizes the same way)
    side = np.stack([pts[q::4] for q in range(4)])
    return LobeRule(1.0 / k, 1.0 / k, side)


def lobe_rule_dirs(mu: np.ndarray, rule: LobeRule, plane_normal: np.ndarray) -> np.ndarray:
    """The directions of `rule` for lobes centred on unit mu (N, 3): (N, 1 + 4P, 3) float32, in
    the order of `rule.weights`, folded above the water plane."""
    mu = np.asarray(mu, np.float32)
    if rule.per_parity == 0:
        return fold_above(mu[:, None, :].copy(), plane_normal)
    t1, t2 = lobe_frame(mu, plane_normal)
    c = rule.side.reshape(-1, 3).astype(np.float32)  # (4P, 3)
    d = c[None, :, 0:1] * mu[:, None] + c[None, :, 1:2] * t1[:, None] + c[None, :, 2:3] * t2[:, None]
    return fold_above(np.concatenate([mu[:, None], d], 1).astype(np.float32), plane_normal)


def lobe_side_dirs(mu: np.ndarray, parity: np.ndarray, rule: LobeRule, plane_normal: np.ndarray) -> np.ndarray:
    """The P side points that parity (M,) in 0..3 traces of the lobes centred on mu (M, 3):
    (M, P, 3) float32, folded above the water."""
    mu = np.asarray(mu, np.float32)
    t1, t2 = lobe_frame(mu, plane_normal)
    c = rule.side.astype(np.float32)[np.asarray(parity, np.int64)]  # (M, P, 3)
    d = c[..., 0:1] * mu[:, None] + c[..., 1:2] * t1[:, None] + c[..., 2:3] * t2[:, None]
    return fold_above(d.astype(np.float32), plane_normal)


def sample_sg(mu: np.ndarray, sharpness: float, n: int, rng: np.random.Generator, plane_normal: np.ndarray) -> np.ndarray:
    """Monte Carlo reference: n directions per lobe drawn exactly from the normalised SG lobe
    around mu (M, 3), folded above the water plane like the sigma points. Inverse CDF of
    u = 1 - cos: u = -log(1 - xi (1 - e^{-2 lam})) / lam; azimuth uniform. -> (M, n, 3) float32."""
    mu = np.asarray(mu, np.float32)
    m = len(mu)
    if not np.isfinite(sharpness) or sharpness >= MIRROR_SHARPNESS:
        return fold_above(np.repeat(mu[:, None, :], n, axis=1), plane_normal)
    lam = float(sharpness)
    xi = rng.random((m, n))
    u = -np.log1p(xi * np.expm1(-2.0 * lam)) / lam
    cos_t = np.clip(1.0 - u, -1.0, 1.0)
    sin_t = np.sqrt(np.maximum(1.0 - cos_t * cos_t, 0.0))
    phi = rng.random((m, n)) * 2.0 * np.pi
    t1, t2 = lobe_frame(mu, plane_normal)
    d = (
        cos_t[..., None] * mu[:, None, :]
        + (sin_t * np.cos(phi))[..., None] * t1[:, None, :]
        + (sin_t * np.sin(phi))[..., None] * t2[:, None, :]
    )
    return fold_above(normalize(d).astype(np.float32), plane_normal)
