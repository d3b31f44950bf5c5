"""Batch SE(3) / SO(3) helpers in pure numpy.

Twists are ordered (rho, phi) = (translation, rotation), matching the joint-error components
(dx, dy, dz, ex, ey, ez) and ROS covariance order (x y z rx ry rz). Every function accepts any
leading batch shape: (..., 3), (..., 6), (..., 3, 3), (..., 4, 4).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# Below this angle the closed forms lose digits; their Taylor series are exact to double precision.
_SMALL_ANGLE = 1e-3


def hat(w: np.ndarray) -> np.ndarray:
    """Return the skew-symmetric matrices of vectors (..., 3) -> (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def _angle_coefficients(theta: np.ndarray):
    """Return a=(1-cos)/t^2, b=(t-sin)/t^3, c=(t^2+2cos-2)/(2t^4), d=(2t-3sin+t cos)/(2t^5)."""
    t = np.asarray(theta, dtype=float)
    small = t < _SMALL_ANGLE
    ts = np.where(small, 1.0, t)
    t2 = t * t
    a = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - np.cos(ts)) / ts**2)
    b = np.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, (ts - np.sin(ts)) / ts**3)
    c = np.where(small, 1 / 24 - t2 / 720 + t2 * t2 / 40320,
                 (ts**2 + 2 * np.cos(ts) - 2) / (2 * ts**4))
    d = np.where(small, 1 / 120 - t2 / 2520 + t2 * t2 / 120960,
                 (2 * ts - 3 * np.sin(ts) + ts * np.cos(ts)) / (2 * ts**5))
    return a, b, c, d


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Return rotation matrices (..., 3, 3) of rotation vectors phi (..., 3) in rad."""
    phi = np.asarray(phi, dtype=float)
    shape = phi.shape[:-1]
    return Rotation.from_rotvec(phi.reshape(-1, 3)).as_matrix().reshape(shape + (3, 3))


def so3_log(rotation: np.ndarray) -> np.ndarray:
    """Return rotation vectors (..., 3) in rad of rotation matrices (..., 3, 3)."""
    rotation = np.asarray(rotation, dtype=float)
    shape = rotation.shape[:-2]
    return Rotation.from_matrix(rotation.reshape(-1, 3, 3)).as_rotvec().reshape(shape + (3,))


def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Return the SO(3) left Jacobian (..., 3, 3) of rotation vectors (..., 3)."""
    theta = np.linalg.norm(phi, axis=-1)
    a, b, _, _ = _angle_coefficients(theta)
    k = hat(phi)
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def _se3_q(rho: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Return Barfoot's Q(rho, phi) block of the SE(3) left Jacobian, (..., 3, 3)."""
    theta = np.linalg.norm(phi, axis=-1)
    _, b, c, d = _angle_coefficients(theta)
    p, r = hat(phi), hat(rho)
    pr, rp = p @ r, r @ p
    prp = pr @ p
    b, c, d = (x[..., None, None] for x in (b, c, d))
    return (0.5 * r + b * (pr + rp + prp) + c * (p @ pr + rp @ p - 3 * prp)
            + d * (prp @ p + p @ prp))


def se3_left_jacobian(xi: np.ndarray) -> np.ndarray:
    """Return the SE(3) left Jacobian (..., 6, 6): exp(xi + d) ~ exp((J_l d)^) exp(xi)."""
    xi = np.asarray(xi, dtype=float)
    rho, phi = xi[..., :3], xi[..., 3:]
    jl = so3_left_jacobian(phi)
    out = np.zeros(xi.shape[:-1] + (6, 6))
    out[..., :3, :3] = jl
    out[..., 3:, 3:] = jl
    out[..., :3, 3:] = _se3_q(rho, phi)
    return out


def se3_right_jacobian(xi: np.ndarray) -> np.ndarray:
    """Return the SE(3) right Jacobian (..., 6, 6): exp(xi + d) ~ exp(xi) exp((J_r d)^)."""
    return se3_left_jacobian(-np.asarray(xi, dtype=float))


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Return homogeneous transforms (..., 4, 4) of twists xi (..., 6) = (rho m, phi rad)."""
    xi = np.asarray(xi, dtype=float)
    rho, phi = xi[..., :3], xi[..., 3:]
    out = np.zeros(xi.shape[:-1] + (4, 4))
    out[..., :3, :3] = so3_exp(phi)
    out[..., :3, 3] = np.einsum("...ij,...j->...i", so3_left_jacobian(phi), rho)
    out[..., 3, 3] = 1.0
    return out


def se3_log(transform: np.ndarray) -> np.ndarray:
    """Return twists (..., 6) of homogeneous transforms (..., 4, 4)."""
    transform = np.asarray(transform, dtype=float)
    phi = so3_log(transform[..., :3, :3])
    jl = so3_left_jacobian(phi)
    rho = np.linalg.solve(jl, transform[..., :3, 3:4])[..., 0]
    return np.concatenate([rho, phi], axis=-1)


def invert(transform: np.ndarray) -> np.ndarray:
    """Return the inverses (..., 4, 4) of rigid transforms (..., 4, 4)."""
    transform = np.asarray(transform, dtype=float)
    rt = np.swapaxes(transform[..., :3, :3], -1, -2)
    out = np.zeros_like(transform)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, transform[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def adjoint(transform: np.ndarray) -> np.ndarray:
    """Return Ad(T) (..., 6, 6) so that T exp(xi) T^-1 = exp(Ad(T) xi), twists (rho, phi)."""
    transform = np.asarray(transform, dtype=float)
    r = transform[..., :3, :3]
    out = np.zeros(transform.shape[:-2] + (6, 6))
    out[..., :3, :3] = r
    out[..., 3:, 3:] = r
    out[..., :3, 3:] = hat(transform[..., :3, 3]) @ r
    return out


def make_transform(rotation: np.ndarray | None = None,
                   translation: np.ndarray | None = None) -> np.ndarray:
    """Return a 4x4 transform from a 3x3 rotation and a 3-vector translation (m)."""
    out = np.eye(4)
    if rotation is not None:
        out[:3, :3] = rotation
    if translation is not None:
        out[:3, 3] = translation
    return out


def pose_from_xyz_quat(xyz: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """Return transforms (..., 4, 4) from positions (..., 3) m and quaternions (..., 4) xyzw."""
    xyz = np.asarray(xyz, dtype=float)
    quat = np.asarray(quat_xyzw, dtype=float)
    shape = xyz.shape[:-1]
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = Rotation.from_quat(quat.reshape(-1, 4)).as_matrix().reshape(shape + (3, 3))
    out[..., :3, 3] = xyz
    out[..., 3, 3] = 1.0
    return out


def quat_from_rotation(rotation: np.ndarray) -> np.ndarray:
    """Return unit quaternions (..., 4) xyzw with w >= 0 for rotations (..., 3, 3)."""
    rotation = np.asarray(rotation, dtype=float)
    shape = rotation.shape[:-2]
    q = Rotation.from_matrix(rotation.reshape(-1, 3, 3)).as_quat()
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(shape + (4,))


def rotation_angle(rotation: np.ndarray) -> np.ndarray:
    """Return the rotation angles (...,) in rad of rotation matrices (..., 3, 3)."""
    return np.linalg.norm(so3_log(rotation), axis=-1)


def pose_gap(target: np.ndarray, reached: np.ndarray) -> np.ndarray:
    """Return (..., 6) (position m, rotation vector rad) from reached to target, both (..., 4, 4).

    Both parts are in the common parent frame: a geometric Jacobian's step that closes the gap.
    """
    target, reached = np.asarray(target, dtype=float), np.asarray(reached, dtype=float)
    rot = so3_log(target[..., :3, :3] @ np.swapaxes(reached[..., :3, :3], -1, -2))
    return np.concatenate([target[..., :3, 3] - reached[..., :3, 3], rot], axis=-1)


def kabsch(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Return the rigid transform target_from_source (4, 4) with target ~ R source + t, the
    least-squares fit for (N, 3) point sets (N >= 3, not all on a line)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    rot, _ = Rotation.align_vectors(target - ct, source - cs)
    r = rot.as_matrix()
    return make_transform(r, ct - r @ cs)
