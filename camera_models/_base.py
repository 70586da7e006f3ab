"""What the three JPL camera models share: the error type, input checks, small vector helpers
and the frozen base class with the CAHV part (C, A, H, V).

The models follow JPL's cmod library (T. Litwin; D. Gennery, "Least-squares camera
calibration including lens distortion and automatic editing of calibration points", 2001,
and "Generalized camera calibration including fish-eye lenses", IJCV 68(3), 2006). Pixels are
(x = sample, y = line), 0-based, (0, 0) the centre of the top-left pixel; lengths in metres.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

#: cmod's EPSILON: below this a denominator counts as zero.
EPSILON = 1e-15

#: Rows per block in the vectorized kernels: big enough to amortise numpy's per-call cost,
#: small enough that the temporaries stay in cache.
CHUNK_ROWS = 1 << 14


class CameraModelError(ValueError):
    """A camera model, or an input to one, cannot be used as given. The message names the
    input (file, vector or array) and the reason, on one line."""


# ----------------------------------------------------------------------------------------
# input checks


def as_vector3(name: str, value: Any) -> np.ndarray:
    """A read-only float64 (3,) copy of ``value``; CameraModelError naming ``name`` if it is
    not three finite numbers."""
    try:
        vec = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise CameraModelError(f"vector {name.upper()}: not numeric ({value!r})") from err
    if vec.shape != (3,):
        raise CameraModelError(f"vector {name.upper()}: expected 3 values, got {vec.size}")
    if not np.all(np.isfinite(vec)):
        raise CameraModelError(f"vector {name.upper()}: non-finite value in {vec.tolist()}")
    vec.setflags(write=False)
    return vec


def as_rows(name: str, values: Any, width: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """``values`` (..., width) as a C-contiguous float64 (N, width) array, and the leading
    shape to give the results back in (``()`` for a single (width,) row)."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != width:
        raise CameraModelError(
            f"{name}: expected shape ({width},) or (N, {width}), got {arr.shape}"
        )
    return np.ascontiguousarray(arr.reshape(-1, width)), arr.shape[:-1]


# ----------------------------------------------------------------------------------------
# row-wise vector helpers on (N, 3) arrays (b may be a (3,) model vector)


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (N,3) arrays: (N,)."""
    return np.einsum("ij,ij->i", a, b)


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product a x b, either operand (N,3) or (3,)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def in_chunks(kernel: Callable[..., tuple], n_rows: int, arrays: tuple, **kwargs) -> tuple:
    """Run ``kernel(*row_blocks, **kwargs)`` over blocks of CHUNK_ROWS rows and concatenate
    each returned array (``None`` outputs stay ``None``)."""
    if n_rows <= CHUNK_ROWS:
        return kernel(*arrays, **kwargs)
    pieces = [
        kernel(*(arr[start : start + CHUNK_ROWS] for arr in arrays), **kwargs)
        for start in range(0, n_rows, CHUNK_ROWS)
    ]
    return tuple(
        None if pieces[0][k] is None else np.concatenate([p[k] for p in pieces])
        for k in range(len(pieces[0]))
    )


def check_rotation(rotation: Any) -> np.ndarray:
    """``rotation`` as a (3,3) proper rotation matrix, or CameraModelError."""
    rot = np.asarray(rotation, dtype=np.float64)
    if rot.shape != (3, 3) or not np.all(np.isfinite(rot)):
        raise CameraModelError(f"rotation: expected a finite (3, 3) matrix, got {rot.shape}")
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9) or np.linalg.det(rot) < 0:
        raise CameraModelError("rotation: not a proper rotation matrix (R R^T != I or det < 0)")
    return rot


# ----------------------------------------------------------------------------------------
# the base class


@dataclass(frozen=True, eq=False, repr=False, kw_only=True)
class CameraModel:
    """Base of CAHV, CAHVOR and CAHVORE: the linear part C, A, H, V (Yakimovsky & Cunningham).

    Attributes
    ----------
    c : (3,) float64, metres
        Camera centre (entrance pupil for CAHVORE at zero field angle), rover frame.
    a : (3,) float64
        Unit axis vector, normal to the image plane.
    h, v : (3,) float64, pixels
        Horizontal and vertical vectors: ``H = hs*H' + hc*A``, ``V = vs*V' + vc*A``.

    Instances are immutable (frozen dataclass, read-only arrays); use :meth:`replace` or
    :meth:`transformed` to get a changed copy.
    """

    c: np.ndarray
    a: np.ndarray
    h: np.ndarray
    v: np.ndarray

    kind: ClassVar[str] = "CAHV"
    VECTOR_NAMES: ClassVar[tuple[str, ...]] = ("c", "a", "h", "v")
    #: Vectors that are directions (rotated, not translated, by :meth:`transformed`).
    DIRECTION_NAMES: ClassVar[tuple[str, ...]] = ("a", "h", "v")

    def __post_init__(self) -> None:
        for name in self.VECTOR_NAMES:
            object.__setattr__(self, name, as_vector3(name, getattr(self, name)))
        if np.linalg.norm(self.a) < 1e-6:
            raise CameraModelError(f"vector A: zero length in {self.kind} model")
        if abs(float(self.a @ np.cross(self.v, self.h))) <= EPSILON:
            raise CameraModelError(f"{self.kind} model: A, H, V are coplanar (degenerate)")

    # --- the CAHV part ------------------------------------------------------------------

    def image_center_px(self) -> tuple[float, float]:
        """(hc, vc) = (A.H, A.V): the image point of the A axis, in pixels."""
        return float(self.a @ self.h), float(self.a @ self.v)

    def focal_lengths_px(self) -> tuple[float, float]:
        """(hs, vs) = (|A x H|, |A x V|): horizontal and vertical focal lengths in pixels."""
        return (
            float(np.linalg.norm(np.cross(self.a, self.h))),
            float(np.linalg.norm(np.cross(self.a, self.v))),
        )

    # --- copies -------------------------------------------------------------------------

    def scalar_fields(self) -> dict[str, float]:
        """Non-vector parameters (CAHVORE's linearity); none for CAHV and CAHVOR."""
        return {}

    def replace(self, **changes: Any):
        """A copy with some vectors (or, for CAHVORE, ``linearity``) changed."""
        allowed = set(self.VECTOR_NAMES) | set(self.scalar_fields())
        unknown = sorted(set(changes) - allowed)
        if unknown:
            raise CameraModelError(
                f"{self.kind}.replace: unknown field(s) {unknown}; allowed {sorted(allowed)}"
            )
        return dataclasses.replace(self, **changes)

    def transformed(self, rotation: Any, translation: Any):
        """The same physical camera after the rigid motion ``p' = R p + t``.

        ``C' = R C + t``; the direction vectors A, H, V (and O) are rotated. H and V carry
        A components (``H = hs H' + hc A``), which rotate with them, so the image is
        unchanged: ``m.transformed(R, t).project(R p + t) == m.project(p)``. R and E (radial
        and entrance-pupil terms) are coefficients, not vectors, and stay as they are
        (cmod_cahvore_move).
        """
        rot = check_rotation(rotation)
        shift = as_vector3("translation", translation)
        changes: dict[str, Any] = {"c": rot @ self.c + shift}
        for name in self.DIRECTION_NAMES:
            changes[name] = rot @ getattr(self, name)
        return dataclasses.replace(self, **changes)

    # --- serialisation, comparison, display --------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form: ``{"model_type": kind, "c": [x, y, z], ...}`` (+ linearity)."""
        out: dict[str, Any] = {"model_type": self.kind}
        for name in self.VECTOR_NAMES:
            out[name] = [float(x) for x in getattr(self, name)]
        out.update(self.scalar_fields())
        return out

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self.to_dict() == other.to_dict()  # type: ignore[union-attr]

    def __hash__(self) -> int:
        return hash(repr(self.to_dict()))

    def __repr__(self) -> str:
        parts = [
            f"{name}=[{', '.join(f'{x:.9g}' for x in getattr(self, name))}]"
            for name in self.VECTOR_NAMES
        ]
        parts += [f"{k}={v:.9g}" for k, v in self.scalar_fields().items()]
        return f"{self.kind}({', '.join(parts)})"

    # --- projection (shape handling here, maths in the subclasses' kernels) ------------

    def _project_kernel(self, points: np.ndarray, jacobian: bool) -> tuple:
        raise CameraModelError(f"{type(self).__name__} has no projection kernel")

    def _unproject_kernel(self, pixels: np.ndarray, jacobian: bool) -> tuple:
        raise CameraModelError(f"{type(self).__name__} has no unprojection kernel")

    def project(self, points: Any, jacobian: bool = False):
        """Project 3D points (rover frame, metres) into the image (cmod ``3d_to_2d``).

        Parameters
        ----------
        points : (N, 3) or (3,) array_like
            (any (..., 3) works: results keep the leading shape)
        jacobian : bool
            Also return d(pixel)/d(point).

        Returns
        -------
        pixels : (N, 2) or (2,)
            (x = sample, y = line). NaN where the point cannot be imaged (see the model's
            class docstring: behind the camera, outside the model's field, Newton failure).
        range_m : (N,) or ()
            cmod's range: the distance along A from C of the (distortion-moved) point.
        d_pixel_d_point : (N, 2, 3) or (2, 3), only if ``jacobian``; NaN where pixels are.

        References
        ----------
        Bajracharya et al. 2007, §3.2-3.3: the ring template is projected through the
        camera model, and the fiducial predicted in each eye; Gennery 2006 (CAHVORE).

        Examples
        --------
        >>> from camera_models import CAHV
        >>> m = CAHV(c=[0, 0, 0], a=[1, 0, 0], h=[512, 1000, 0], v=[512, 0, 1000])
        >>> pixels, range_m = m.project([2.0, 0.1, -0.2])
        >>> pixels.round(3).tolist(), float(range_m)
        ([562.0, 412.0], 2.0)
        """
        rows, lead = as_rows("points", points, 3)
        out = in_chunks(self._project_kernel, rows.shape[0], (rows,), jacobian=jacobian)
        pixels, range_m, d_pixel = out
        pixels = pixels.reshape(*lead, 2)
        range_m = range_m[0] if lead == () else range_m.reshape(lead)  # a numpy scalar for ()
        if not jacobian:
            return pixels, range_m
        return pixels, range_m, d_pixel.reshape(*lead, 2, 3)

    def unproject(self, pixels: Any, jacobian: bool = False):
        """Rays through image points (cmod ``2d_to_3d``).

        Parameters
        ----------
        pixels : (N, 2) or (2,) array_like
            (x = sample, y = line); any (..., 2) works, results keep the leading shape.
        jacobian : bool
            Also return d(origin)/d(pixel) and d(direction)/d(pixel).

        Returns
        -------
        origins : (N, 3) or (3,)
            Ray origins, metres (C, or the entrance pupil for CAHVORE).
        directions : (N, 3) or (3,)
            Ray directions, unit length (for CAHVORE to the precision of |O| = 1, as cmod).
            NaN where the pixel has no ray (see the class docstring).
        d_origin_d_pixel, d_direction_d_pixel : (N, 3, 2) or (3, 2), only if ``jacobian``.

        References
        ----------
        Bajracharya et al. 2007, §3.3: the detected centres' rays, triangulated by eq. 4.

        Examples
        --------
        >>> from camera_models import CAHV
        >>> m = CAHV(c=[0, 0, 0], a=[1, 0, 0], h=[512, 1000, 0], v=[512, 0, 1000])
        >>> origin, direction = m.unproject([562.0, 412.0])
        >>> (direction * 2.0 / direction[0]).round(6).tolist()    # back to the point above
        [2.0, 0.1, -0.2]
        """
        rows, lead = as_rows("pixels", pixels, 2)
        out = in_chunks(self._unproject_kernel, rows.shape[0], (rows,), jacobian=jacobian)
        origins, directions, d_origin, d_direction = out
        origins, directions = origins.reshape(*lead, 3), directions.reshape(*lead, 3)
        if not jacobian:
            return origins, directions
        return origins, directions, d_origin.reshape(*lead, 3, 2), d_direction.reshape(*lead, 3, 2)


def crop_camera_model(camera_model, origin_px):
    """The camera model of a sub-window whose pixel (0, 0) is ``origin_px`` of the full
    image: ``H' = H - x0 A``, ``V' = V - y0 A`` (exact for CAHV, CAHVOR and CAHVORE, whose
    distortion acts on rays, before H and V)."""
    x0, y0 = (float(v) for v in origin_px)
    return camera_model.replace(h=camera_model.h - x0 * camera_model.a,
                                v=camera_model.v - y0 * camera_model.a)


def invalidate(mask: np.ndarray, *arrays: np.ndarray | None) -> None:
    """Set rows of each array to NaN where ``mask`` is True (in place)."""
    if not mask.any():
        return
    for arr in arrays:
        if arr is not None:
            arr[mask] = np.nan
