"""Rigid and similarity transforms, ``T_target_from_source``.

A transform maps ``p_target = s * R @ p_source + t`` (docs/methods.md §2). Transforms are
immutable, compose with ``@`` (``T_C_from_A = T_C_from_B @ T_B_from_A``) and invert
exactly (no re-fit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.errors import GeometryError, InputError

_ORTHO_TOL = 1e-9


def _as_points(points) -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    if arr.ndim == 1:
        arr = arr.reshape(1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"expected points of shape (N, 3), got {arr.shape}")
    return arr


def check_rotation(R: np.ndarray, tol: float = _ORTHO_TOL) -> np.ndarray:
    """Return R as a (3, 3) float array if it is a proper rotation, else raise."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise GeometryError(f"a rotation must be a finite 3x3 matrix, got shape {R.shape}")
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > tol:
        raise GeometryError(f"matrix is not orthonormal (|R R^T - I| = {err:.3g})")
    if np.linalg.det(R) < 0:
        raise GeometryError("matrix is a reflection (det R = -1), not a rotation")
    return R


@dataclass(frozen=True)
class Transform:
    """``p_target = scale * R @ p_source + t``.

    R     : (3, 3) proper rotation
    t     : (3,) mm
    scale : dimensionless, 1.0 for a rigid transform
    """

    R: np.ndarray
    t: np.ndarray
    scale: float = 1.0

    def __post_init__(self) -> None:
        R = np.array(self.R, dtype=float).reshape(3, 3)
        t = np.array(self.t, dtype=float).reshape(3)
        if not np.all(np.isfinite(t)) or not np.isfinite(self.scale) or self.scale <= 0:
            raise GeometryError("a transform needs a finite translation and a positive scale")
        R.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "scale", float(self.scale))

    @classmethod
    def identity(cls) -> Transform:
        return cls(np.eye(3), np.zeros(3), 1.0)

    @classmethod
    def from_matrix4(cls, M) -> Transform:
        """From a 4x4 homogeneous matrix ``[[sR, t], [0, 0, 0, 1]]``."""
        M = np.asarray(M, dtype=float)
        if M.shape != (4, 4) or not np.all(np.isfinite(M)):
            raise InputError(f"expected a finite 4x4 matrix, got shape {M.shape}")
        if np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-12:
            raise InputError("the last row of a 4x4 transform must be 0 0 0 1")
        sR = M[:3, :3]
        det = np.linalg.det(sR)
        if det <= 0:
            raise GeometryError("the 3x3 block is a reflection or singular")
        s = det ** (1.0 / 3.0)
        return cls(check_rotation(sR / s, tol=1e-7), M[:3, 3], s)

    def matrix4(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = self.scale * self.R
        M[:3, 3] = self.t
        return M

    def apply(self, points) -> np.ndarray:
        """points : (N, 3) or (3,) mm in the source frame -> same shape in the target frame."""
        arr = np.asarray(points, dtype=float)
        out = self.scale * _as_points(arr) @ self.R.T + self.t
        return out.reshape(arr.shape)

    def apply_vectors(self, vectors) -> np.ndarray:
        """Directions (no translation, no scale)."""
        arr = np.asarray(vectors, dtype=float)
        return (_as_points(arr) @ self.R.T).reshape(arr.shape)

    def __matmul__(self, other: Transform) -> Transform:
        """``(self @ other)(p) == self(other(p))``."""
        if not isinstance(other, Transform):
            return NotImplemented
        return Transform(self.R @ other.R, self.scale * self.R @ other.t + self.t, self.scale * other.scale)

    def inverse(self) -> Transform:
        """Exact inverse: ``p_source = (1/s) R^T (p_target - t)``."""
        Rt = self.R.T
        return Transform(Rt, -(Rt @ self.t) / self.scale, 1.0 / self.scale)

    def euler(self, seq: str = "ZXY") -> tuple[str, np.ndarray]:
        """Euler angles in rad for the named sequence, returned with the sequence.

        Upper-case sequences are intrinsic, lower-case extrinsic (scipy's convention).
        The seed paper uses intrinsic ZXY (alpha, beta, gamma).
        """
        from scipy.spatial.transform import (
            Rotation,  # lazy import: scipy only where Euler angles are shown
        )

        return seq, Rotation.from_matrix(self.R).as_euler(seq)

    @classmethod
    def from_euler(cls, seq: str, angles_rad, t=(0.0, 0.0, 0.0), scale: float = 1.0) -> Transform:
        from scipy.spatial.transform import (
            Rotation,  # lazy import: scipy only where Euler angles are shown
        )

        return cls(Rotation.from_euler(seq, angles_rad).as_matrix(), t, scale)

    def rotation_angle(self) -> float:
        """Angle of the rotation, rad (0..pi)."""
        R = self.R
        v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # 2 sin(a) axis
        return float(np.arctan2(np.linalg.norm(v), np.trace(R) - 1.0))  # precise near 0

    def to_dict(self) -> dict:
        return {"rotation": self.R.tolist(), "translation": self.t.tolist(), "scale": self.scale}

    @classmethod
    def from_dict(cls, d: dict) -> Transform:
        return cls(np.array(d["rotation"]), np.array(d["translation"]), float(d.get("scale", 1.0)))


def rotation_about(axis, angle_rad: float) -> np.ndarray:
    """Rodrigues rotation matrix about a unit axis."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * (K @ K)


def rotation_aligning(a, b) -> np.ndarray:
    """The smallest rotation taking unit direction a onto unit direction b."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    sn = np.linalg.norm(v)
    if sn < 1e-15:
        if c > 0:
            return np.eye(3)
        # 180 degrees about any axis perpendicular to a
        perp = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0, 1.0, 0])
        return rotation_about(perp, np.pi)
    return rotation_about(v / sn, np.arctan2(sn, c))
