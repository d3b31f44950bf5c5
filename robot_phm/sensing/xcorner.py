"""Sub-pixel chessboard corners by fitting a model of the imaged X-junction to the pixel values.

cv2.cornerSubPix (gradients orthogonal to the corner direction) and every method that
interpolates the image between pixels lock onto the pixel grid when the optics are sharp: an edge
blurred less than a pixel is not band-limited, so its samples do not say where it lies between
pixels except through the exact shape of the pixel's response. Measured on renders of this
project's plate with a sharp lens, cornerSubPix is off by 0.04-0.09 px per corner depending on
the corner's sub-pixel phase (0.02 px at 1 px of blur).

This module fits, per corner, the grey values the sensor records of two straight edges crossing
at c: v(p) = M + A E1(p) E2(p), where E_i is an ideal step along line i blurred by a Gaussian of
sd sigma (the optics) and averaged over the pixel's square (the sensor). The pixel average along
a line's normal n = (cos t, sin t) is the mean over U(-|cos t|/2, ..) + U(-|sin t|/2, ..): a
trapezoid, integrated in closed form through the second antiderivative of erf. Seven
parameters per corner (cx cy, the two normals' angles, log sigma, M, A), Levenberg-Marquardt,
all corners of an image at once. Only pixels whose board offset from the corner lies inside the
white gap before the markers' black borders are used, so that no other edge is in the window.

The fitted sigma (px) is the image's sharpness at that corner, reported as a by-product.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_SQRT2 = np.sqrt(2.0)
_FLOOR = 1e-6                      # |cos| or |sin| of a normal below this is treated as this
_SIGMA_LIMITS = (0.03, 4.0)        # px: a fit outside these did not find an edge pair
# Largest LM step: cx cy (px), the normals' angles (rad), log sigma, level and amplitude (grey).
_MAX_STEP = np.array([0.5, 0.5, 0.3, 0.3, 0.7, 50.0, 50.0])


@dataclass(frozen=True)
class CornerFit:
    """The refined corners of one image; `ok` says which fits are trusted."""

    pixels: np.ndarray        # (n, 2) px, OpenCV convention (pixel centres at integers)
    sigma_px: np.ndarray      # (n,) fitted optical blur (Gaussian sd) at each corner
    rms: np.ndarray           # (n,) grey-level RMS of the fit's residuals
    pixels_used: np.ndarray   # (n,) int
    ok: np.ndarray            # (n,) bool


def pixel_edge(d: np.ndarray, a: np.ndarray, b: np.ndarray, sigma: np.ndarray):
    """Return (E, dE/dd, dE/dlog sigma): the pixel-averaged, blurred sign of a line distance d.

    a, b: |cos|, |sin| of the line normal's angle (the pixel square projected on the normal is
    U(-a/2, a/2) + U(-b/2, b/2)). E = E[erf((d + X) / (sqrt(2) sigma))], between -1 and 1. With
    g = erf(t / (sqrt(2) sigma)) and phi the normal density of sd sigma, the antiderivatives are
    F1 = t g + 2 sigma^2 phi and F2 = (t^2 + sigma^2) g / 2 + sigma^2 t phi; dF2/dsigma = sigma g.
    """
    inv = 1.0 / (_SQRT2 * sigma[..., None])
    half_a, half_b = 0.5 * a[..., None], 0.5 * b[..., None]
    t = d[..., None] + np.concatenate([half_a + half_b, half_a - half_b, half_b - half_a,
                                       -half_a - half_b], axis=-1)
    u = t * inv
    gauss = np.exp(-u * u)
    g = _erf(u, gauss)
    s2 = (sigma * sigma)[..., None]
    phi = gauss * (inv / np.sqrt(np.pi))             # normal density of sd sigma at t
    f2 = 0.5 * (t * t + s2) * g + s2 * t * phi
    f1 = t * g + 2.0 * s2 * phi
    area = a * b

    def second_difference(f):
        return (f[..., 0] - f[..., 1] - f[..., 2] + f[..., 3]) / area

    return second_difference(f2), second_difference(f1), s2[..., 0] * second_difference(g)


def _erf(x: np.ndarray, gauss: np.ndarray) -> np.ndarray:
    """Return erf(x) given exp(-x^2), to 1.5e-7 (Abramowitz & Stegun 7.1.26).

    scipy.special.erf costs 30 ns per value here, 4x the rest of the model; this reuses the
    exponential the model needs anyway. 1.5e-7 of the edge contrast is 3e-5 grey levels.
    """
    z = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * z)
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027
                                                                          + t * 1.061405429))))
    return np.copysign(1.0 - poly * gauss, x)


def _model(params: np.ndarray, px: np.ndarray, py: np.ndarray, *, jacobian: bool = True):
    """Return the model grey values (n, m) and their Jacobian (n, m, 7) at pixel centres."""
    cx, cy, t1, t2, log_sigma, level, amp = (params[:, i:i + 1] for i in range(7))
    sigma = np.exp(log_sigma)
    x, y = px - cx, py - cy
    edges = []
    for theta in (t1, t2):
        c, s = np.cos(theta), np.sin(theta)
        a, b = np.maximum(np.abs(c), _FLOOR), np.maximum(np.abs(s), _FLOOR)
        e, de, ds = pixel_edge(c * x + s * y, a, b, sigma)
        edges.append((e, de, ds, c, s, c * y - s * x))
    (e1, de1, ds1, c1, s1, dt1), (e2, de2, ds2, c2, s2, dt2) = edges
    value = level + amp * e1 * e2
    if not jacobian:
        return value, None
    jac = np.empty(value.shape + (7,))
    jac[..., 0] = -amp * (de1 * e2 * c1 + e1 * de2 * c2)
    jac[..., 1] = -amp * (de1 * e2 * s1 + e1 * de2 * s2)
    # The angles also change the pixel's projected width (a, b); leaving that out of the
    # Jacobian slows convergence a little and does not move the optimum.
    jac[..., 2] = amp * de1 * dt1 * e2
    jac[..., 3] = amp * e1 * de2 * dt2
    jac[..., 4] = amp * (ds1 * e2 + e1 * ds2)
    jac[..., 5] = 1.0
    jac[..., 6] = e1 * e2
    return value, jac


def refine_corners(image: np.ndarray, pixels: np.ndarray, axes: np.ndarray, half_gap, *,
                   sigma0: float = 0.7, iterations: int = 12) -> CornerFit:
    """Fit the X-junction model at each corner of a grey image.

    pixels (n, 2): starting points within ~0.5 px (e.g. cornerSubPix). axes (n, 2, 2): the
    image direction and scale (px per m) of the board's x (column 0) and y (column 1) at each
    corner, from the board-to-image homography. half_gap (m): pixels whose board offset from the
    corner is within +-half_gap (scalar or per corner) on both axes are fitted (keep it inside
    the markers' gap, less the blur's reach).
    """
    with np.errstate(all="ignore"):         # a corner whose fit runs away is flagged, not fatal
        return _refine(np.asarray(image),
                       np.asarray(pixels, dtype=np.float64).reshape(-1, 2), axes, half_gap,
                       sigma0, iterations)


def _refine(img, pixels, axes, half_gap, sigma0, iterations) -> CornerFit:
    n = len(pixels)
    if n == 0:
        empty = np.zeros(0)
        return CornerFit(np.zeros((0, 2)), empty, empty, np.zeros(0, int), np.zeros(0, bool))
    h, w = img.shape
    half_gap = np.broadcast_to(np.asarray(half_gap, dtype=np.float64), (n,))
    reach = int(np.ceil(np.abs(axes).sum(axis=2).max() * max(half_gap.max(), 0.0))) + 1
    grid = np.arange(-reach, reach + 1)
    gx, gy = np.meshgrid(grid, grid)
    base = np.round(pixels).astype(int)
    px = base[:, :1] + gx.ravel()[None]
    py = base[:, 1:] + gy.ravel()[None]
    offset = np.stack([px - pixels[:, :1], py - pixels[:, 1:]], axis=-1)
    # Board metres of each pixel; a corner whose axes are degenerate is fitted on no pixel.
    regular = np.abs(np.linalg.det(axes)) > 1e-6 * np.abs(axes).max(axis=(1, 2)) ** 2
    inverse = np.linalg.inv(np.where(regular[:, None, None], axes, np.eye(2)))
    board = offset @ inverse.transpose(0, 2, 1)
    inside = (np.abs(board) <= half_gap[:, None, None]).all(axis=-1) & regular[:, None]
    inside &= (px >= 0) & (px < w) & (py >= 0) & (py < h)
    # Gather each corner's pixels to the front, padded to the largest count (padding masked).
    take = np.argsort(~inside, axis=1, kind="stable")[:, :max(int(inside.sum(1).max()), 1)]
    px, py = np.take_along_axis(px, take, 1), np.take_along_axis(py, take, 1)
    mask = np.take_along_axis(inside, take, 1)
    weight = mask.astype(np.float64)
    values = img[np.clip(py, 0, h - 1), np.clip(px, 0, w - 1)].astype(np.float64)
    used = mask.sum(axis=1)

    # Start: the edge lines run along the board axes, so their normals are the axes turned by 90
    # degrees; level and amplitude by linear least squares on that start.
    ax, ay = axes[:, :, 0], axes[:, :, 1]
    params = np.column_stack([pixels, np.arctan2(ax[:, 0], -ax[:, 1]),
                              np.arctan2(ay[:, 0], -ay[:, 1]), np.full(n, np.log(sigma0)),
                              np.zeros(n), np.ones(n)])
    product = _model(params, px, py, jacobian=False)[0] - 1.0       # e1 * e2 with M=0, A=1
    sw, sp = weight.sum(1), (weight * product).sum(1)
    spp, sv, spv = (weight * product ** 2).sum(1), (weight * values).sum(1), (
        weight * product * values).sum(1)
    det = sw * spp - sp ** 2
    good = det > 1e-9
    params[:, 6] = np.where(good, (sw * spv - sp * sv) / np.where(good, det, 1.0), 0.0)
    params[:, 5] = np.where(good, (sv - params[:, 6] * sp) / np.maximum(sw, 1), 0.0)

    # Levenberg-Marquardt, per corner; the model and its Jacobian come from one call at each
    # trial point, which is kept (with its Jacobian) where it lowered the cost.
    damping = np.full(n, 1e-3)
    value, jac = _model(params, px, py)
    cost = (weight * (values - value) ** 2).sum(1)
    for _ in range(iterations):
        jw = jac * weight[..., None]
        jwt = jw.transpose(0, 2, 1)
        normal = jwt @ jw
        gradient = (jwt @ (weight * (values - value))[..., None])[..., 0]
        diag = np.maximum(np.diagonal(normal, axis1=1, axis2=2), 1e-12)
        normal = normal + damping[:, None, None] * diag[:, None, :] * np.eye(7)
        step = np.linalg.solve(normal, gradient[..., None])[..., 0]
        np.clip(step, -_MAX_STEP, _MAX_STEP, out=step)
        trial = params + step
        trial_value, trial_jac = _model(trial, px, py)
        trial_cost = (weight * (values - trial_value) ** 2).sum(1)
        better = trial_cost <= cost
        params = np.where(better[:, None], trial, params)
        value = np.where(better[:, None], trial_value, value)
        jac = np.where(better[:, None, None], trial_jac, jac)
        cost = np.where(better, trial_cost, cost)
        damping = np.where(better, damping * 0.3, damping * 10.0)
        if np.abs(step[:, :2]).max() < 1e-3:        # px, accepted or not: all have settled
            break
    sigma = np.exp(params[:, 4])
    rms = np.sqrt(cost / np.maximum(used - 7, 1))
    moved = np.linalg.norm(params[:, :2] - pixels, axis=1)
    ok = ((used >= 12) & (moved < 1.0) & (sigma > _SIGMA_LIMITS[0]) & (sigma < _SIGMA_LIMITS[1])
          & np.isfinite(params).all(axis=1)
          & (np.abs(params[:, 6]) > 8.0 * np.maximum(rms, 0.5)))
    return CornerFit(params[:, :2].copy(), sigma, rms, used, ok)
