"""Rigid poses, θu rotations and the homography a plane induces between two cameras.

Frames and names follow ViSP (Bateux et al. Sec. III): ``aTb`` is the 4x4 homogeneous
transform that expresses frame ``b`` in frame ``a``, so a point ``X_b`` of frame ``b``
is ``X_a = aRb X_b + atb`` in frame ``a``, ``atb`` being the origin of ``b`` seen from
``a``; ``aTb @ bTc = aTc`` and ``inv(aTb) = bTa``.  Cameras follow OpenCV (x right,
y down, z forward, :mod:`vsdata.camera`).  The names used in the pose task:

* ``c0`` the reference camera (the pose ``r0`` where ``I0`` was taken), ``c`` the
  current (or a virtual) camera, ``c*`` the desired one.
* A pose as a 6-vector is ``(atb, θu)`` (metres, radians), ``θu`` the angle-axis of
  ``aRb``: the label of a view is ``pose_vector(c0Tc)``.

The plane is given in the reference camera: ``n`` unit, ``d > 0`` metres, its points
``X0`` satisfy ``nᵀ X0 = d``, with ``n`` pointing away from the camera (the board seen
from above, straight down the optical axis: ``n = (0, 0, 1)``, ``d`` the height).  With
``(R, t) = c0Tc``, a plane point maps into the current camera as
``X_c = Rᵀ (X0 − t) = Rᵀ (I − t nᵀ/d) X0``, so the pixels of ``I0`` map to those of the
current view by

    ``H = K_c  cRc0 (I − c0tc nᵀ / d)  K0⁻¹  =  K_c (cRc0 + ctc0 nᵀ / d) K0⁻¹``

(the second form is DESIGN.md's ``X = R X0 + t`` with ``(R, t) = cTc0``).  ``H`` is
what ``cv2.warpPerspective(I0, H, size)`` takes to draw the current view.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from vsdata.errors import PoseError
from vsdata.types import FloatArray

_ROTATION_TOL = 1e-6
_SMALL_ANGLE = 1e-7


def _finite(name: str, value: ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise PoseError(f"{name}: expected numbers of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise PoseError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise PoseError(f"{name}: contains NaN or inf")
    return arr


def check_rotation(R: ArrayLike, name: str = "rotation") -> FloatArray:
    """``R`` as a float64 3x3 proper rotation (PoseError otherwise)."""
    rot = _finite(name, R, (3, 3))
    if not np.allclose(rot.T @ rot, np.eye(3), atol=_ROTATION_TOL) or np.linalg.det(rot) <= 0:
        raise PoseError(f"{name}: not a proper rotation matrix (RᵀR ≠ I or det ≤ 0)")
    return rot


def check_pose(T: ArrayLike, name: str = "pose") -> FloatArray:
    """``T`` as a float64 4x4 homogeneous rigid transform (PoseError otherwise)."""
    mat = _finite(name, T, (4, 4))
    if not np.allclose(mat[3], (0.0, 0.0, 0.0, 1.0), atol=1e-12):
        raise PoseError(f"{name}: last row must be (0, 0, 0, 1), got {mat[3].tolist()}")
    check_rotation(mat[:3, :3], f"{name}: rotation")
    return mat


def homogeneous(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """The 4x4 transform ``aTb`` of the rotation ``aRb`` and the translation ``atb``."""
    out = np.eye(4)
    out[:3, :3] = check_rotation(R)
    out[:3, 3] = _finite("translation", t, (3,))
    return out


def inverse(T: ArrayLike) -> FloatArray:
    """``inv(aTb) = bTa``, computed as ``(Rᵀ, −Rᵀ t)``."""
    mat = check_pose(T)
    out = np.eye(4)
    out[:3, :3] = mat[:3, :3].T
    out[:3, 3] = -mat[:3, :3].T @ mat[:3, 3]
    return out


def skew(w: ArrayLike) -> FloatArray:
    """The cross-product matrix ``[w]×`` with ``[w]× x = w × x``."""
    x, y, z = _finite("vector", w, (3,))
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_from_thetau(thetau: ArrayLike) -> FloatArray:
    """The rotation of angle ``θ = |θu|`` (radians) about the unit axis ``u`` (Rodrigues)."""
    tu = _finite("thetau", thetau, (3,))
    theta = float(np.linalg.norm(tu))
    K = skew(tu)
    if theta < _SMALL_ANGLE:
        return np.eye(3) + K + 0.5 * K @ K
    a = math.sin(theta) / theta
    b = (1.0 - math.cos(theta)) / (theta * theta)
    out: FloatArray = np.eye(3) + a * K + b * K @ K
    return out


def thetau_from_rotation(R: ArrayLike) -> FloatArray:
    """``θu`` (radians, ``0 <= θ <= π``) of a rotation; stable near 0 and near π."""
    rot = check_rotation(R)
    cos_theta = max(-1.0, min(1.0, 0.5 * (float(np.trace(rot)) - 1.0)))
    vee = 0.5 * np.array(
        [rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]]
    )  # = sin(θ) u
    sin_theta = float(np.linalg.norm(vee))
    theta = math.atan2(sin_theta, cos_theta)
    if theta < _SMALL_ANGLE:
        return vee  # θ ≈ sin θ
    if theta < math.pi - 1e-3:
        out: FloatArray = vee * (theta / sin_theta)
        return out
    # Near π, sin θ u carries too little of the axis; the symmetric part carries it:
    # (R + Rᵀ)/2 = cos θ I + (1 − cos θ) u uᵀ.
    uu = (0.5 * (rot + rot.T) - cos_theta * np.eye(3)) / (1.0 - cos_theta)
    k = int(np.argmax(np.diag(uu)))
    axis = uu[:, k] / math.sqrt(max(uu[k, k], 1e-300))
    if float(axis @ vee) < 0:  # the sign sin θ u still gives (u and −u are alike at π)
        axis = -axis
    axis /= np.linalg.norm(axis)
    return axis * theta


def pose_vector(T: ArrayLike) -> FloatArray:
    """The 6-vector ``(atb, θu)`` (metres, radians) of ``aTb``."""
    mat = check_pose(T)
    return np.concatenate([mat[:3, 3], thetau_from_rotation(mat[:3, :3])])


def pose_from_vector(v: ArrayLike) -> FloatArray:
    """The 4x4 ``aTb`` of the 6-vector ``(atb, θu)`` (metres, radians)."""
    vec = _finite("pose vector", v, (6,))
    return homogeneous(rotation_from_thetau(vec[3:]), vec[:3])


def exp_twist(v: ArrayLike, w: ArrayLike, dt: float) -> FloatArray:
    """``cTc'``: where the camera frame goes after moving for ``dt`` seconds with the
    constant twist ``(v, ω)`` (m/s, rad/s) expressed in its own frame (the se(3)
    exponential)."""
    lin = _finite("v", v, (3,)) * dt
    ang = _finite("w", w, (3,)) * dt
    theta = float(np.linalg.norm(ang))
    K = skew(ang)
    R = rotation_from_thetau(ang)
    if theta < _SMALL_ANGLE:
        V = np.eye(3) + 0.5 * K
    else:
        V = (
            np.eye(3)
            + (1.0 - math.cos(theta)) / theta**2 * K
            + (theta - math.sin(theta)) / theta**3 * K @ K
        )
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = V @ lin
    return out


def check_plane(n: ArrayLike, d: float) -> tuple[FloatArray, float]:
    """A plane ``nᵀX = d`` in a camera's frame that lies in front of it: ``n`` made unit,
    ``d > 0`` (the camera is not on it, ``n`` points away from the camera) and the optical
    axis meets it ahead (``n_z > 0``).  PoseError otherwise."""
    normal = _finite("plane normal", n, (3,))
    norm = float(np.linalg.norm(normal))
    if norm < 1e-12:
        raise PoseError("plane normal: must not be the zero vector")
    if not math.isfinite(d):
        raise PoseError(f"plane distance: must be finite, got {d!r}")
    normal = normal / norm
    dist = float(d) / norm
    if dist <= 0:
        raise PoseError(
            f"plane: distance {dist:.6g} m: the plane must lie in front of the camera"
            " (d > 0 with n pointing away from it)"
        )
    if normal[2] <= 1e-9:
        raise PoseError(
            f"plane: normal {normal.round(6).tolist()} makes the optical axis miss it:"
            " the plane does not lie in front of the camera"
        )
    return normal, dist


def plane_in(cTc0: ArrayLike, n0: ArrayLike, d0: float) -> tuple[FloatArray, float]:
    """The plane ``n0ᵀ X0 = d0`` of camera ``c0`` in the frame of camera ``c`` (``cTc0``):
    ``n = cRc0 n0``, ``d = d0 + nᵀ ctc0``."""
    mat = check_pose(cTc0, "cTc0")
    normal = mat[:3, :3] @ _finite("plane normal", n0, (3,))
    return normal, float(d0 + normal @ mat[:3, 3])


def plane_homography(
    K0: ArrayLike, c0Tc: ArrayLike, n: ArrayLike, d: float, Kc: ArrayLike | None = None
) -> FloatArray:
    """The homography from the pixels of the reference camera ``c0`` (intrinsics ``K0``)
    to those of the camera ``c`` at ``c0Tc`` (intrinsics ``Kc``, default ``K0``) induced by
    the plane ``nᵀ X0 = d`` of ``c0``: ``H = Kc cRc0 (I − c0tc nᵀ/d) K0⁻¹``, scaled so that
    ``H[2, 2] = 1``.

    PoseError when the plane does not lie in front of both cameras.
    """
    k0 = _finite("K0", K0, (3, 3))
    kc = k0 if Kc is None else _finite("Kc", Kc, (3, 3))
    mat = check_pose(c0Tc, "c0Tc")
    normal, dist = check_plane(n, d)
    try:
        check_plane(*plane_in(inverse(mat), normal, dist))
    except PoseError as exc:
        raise PoseError(f"the camera at c0Tc: {exc}") from None
    R, t = mat[:3, :3], mat[:3, 3]
    H = kc @ R.T @ (np.eye(3) - np.outer(t, normal) / dist) @ np.linalg.inv(k0)
    out: FloatArray = H / H[2, 2]
    return out


def pose_from_plane_homography(
    H: ArrayLike, K0: ArrayLike, n: ArrayLike, d: float, Kc: ArrayLike | None = None
) -> FloatArray:
    """``c0Tc`` from the homography ``H`` that the plane ``nᵀ X0 = d`` of ``c0`` induces
    (the inverse of :func:`plane_homography`; any scale of ``H``).

    With the plane known the decomposition is unique: ``M = K_c⁻¹ H K0 = λ Rᵀ (I − t nᵀ/d)``
    maps every direction ``a ⊥ n`` to ``λ Rᵀ a``, so ``Rᵀ`` is the rotation (orthogonal
    Procrustes) taking two such directions and ``n`` to ``M a/λ``, ``M b/λ`` and their
    cross product, ``λ`` the mean length ``|M a|``; then ``M n/λ = Rᵀ (n − t/d)`` gives
    ``t = d (n − R M n/λ)``.  A measured ``H`` is fitted in the least-squares sense.

    PoseError when ``H`` is not finite or degenerate, or maps the plane behind the camera.
    """
    h = _finite("H", H, (3, 3))
    k0 = _finite("K0", K0, (3, 3))
    kc = k0 if Kc is None else _finite("Kc", Kc, (3, 3))
    normal, dist = check_plane(n, d)
    M = np.linalg.inv(kc) @ h @ k0
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    Ma, Mb = M @ a, M @ b
    scale = 0.5 * (float(np.linalg.norm(Ma)) + float(np.linalg.norm(Mb)))
    if not (math.isfinite(scale) and scale > 1e-12):
        raise PoseError("H: degenerate (it maps the plane to a line or a point)")
    # the sign of H's scale: the plane's point on c0's optical axis lies ahead of c too
    if float(M[2, 2]) < 0:
        scale = -scale
    u, v = Ma / scale, Mb / scale
    src = np.stack([a, b, normal], axis=1)
    dst = np.stack([u, v, np.cross(u, v)], axis=1)
    U, _, Vt = np.linalg.svd(dst @ src.T)
    Rt = U @ np.diag([1.0, 1.0, float(np.linalg.det(U @ Vt))]) @ Vt
    R = Rt.T
    t = dist * (normal - R @ (M @ normal) / scale)
    return homogeneous(R, t)


def intrinsics(width: int, height: int, fovy: float) -> FloatArray:
    """``K`` of a camera whose vertical field of view ``fovy`` (radians) spans ``height``
    pixels, principal point at the centre, integer pixel coordinates at pixel centres
    (MuJoCo's cameras, :func:`plant.sim.render.camera_from_mujoco`)."""
    if not (0.0 < fovy < math.pi) or width < 1 or height < 1:
        raise PoseError(
            f"intrinsics: need 0 < fovy < π and a positive size, got {fovy}, {width}x{height}"
        )
    f = 0.5 * height / math.tan(0.5 * fovy)
    return np.array([[f, 0.0, 0.5 * (width - 1)], [0.0, f, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])


def rescale_intrinsics(K: ArrayLike, scale: float) -> FloatArray:
    """``K`` of the same camera with its image resized by ``scale`` (pixel centres kept:
    ``c' = (c + 0.5) s − 0.5``)."""
    k = _finite("K", K, (3, 3)).copy()
    k[0, 0] *= scale
    k[1, 1] *= scale
    k[0, 2] = (k[0, 2] + 0.5) * scale - 0.5
    k[1, 2] = (k[1, 2] + 0.5) * scale - 0.5
    return k


__all__ = [
    "check_plane",
    "check_pose",
    "check_rotation",
    "exp_twist",
    "homogeneous",
    "intrinsics",
    "inverse",
    "plane_homography",
    "plane_in",
    "pose_from_plane_homography",
    "pose_from_vector",
    "pose_vector",
    "rescale_intrinsics",
    "rotation_from_thetau",
    "skew",
    "thetau_from_rotation",
]
