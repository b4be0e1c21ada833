"""Checks of calibration samples before any solve: joint units and limits, corner order, repeated poses,
pose diversity. Each failure is a :class:`CalibrationError` that names what is wrong in the input."""

from __future__ import annotations

import numpy as np

from vinejax.calibration.lie import matrix_to_rotvec
from vinejax.calibration.samples import CalibrationSamples
from vinejax.errors import CalibrationError

#: Joint order of the samples' ``joints`` rows.
ARM_JOINTS = ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")
#: One encoder tick of the XL430 (4096 per turn), rad.
TICK_RAD = 2 * np.pi / 4096


def check_joint_units(samples: CalibrationSamples, lower: np.ndarray, upper: np.ndarray, *,
                      tol_rad: float = 0.05) -> None:
    """Refuse joint readings outside the limits (lower, upper (5,) rad, ± tol_rad), naming degrees if they fit.

    Readings in degrees exceed a revolute joint's range at once; they are reported as such when the
    same numbers times π/180 are inside the limits.
    """
    q = samples.joints
    lo, hi = np.asarray(lower, float) - tol_rad, np.asarray(upper, float) + tol_rad
    out = (q < lo) | (q > hi)
    if not out.any():
        return
    i, j = np.argwhere(out)[0]
    where = f"{ARM_JOINTS[j]} reads {q[i, j]:.2f} in {samples.names[i]!r}, outside its limits " \
            f"[{lower[j]:.2f}, {upper[j]:.2f}] rad"
    qr = np.radians(q)
    if np.all((qr >= lo) & (qr <= hi)):
        raise CalibrationError(f"the joint angles look like degrees ({where}; {int(out.sum())} readings out of "
                               "range): the samples file holds radians, convert with × π/180")
    raise CalibrationError(f"joint angle out of range: {where}; check the units (rad) and the joint order "
                           f"({', '.join(ARM_JOINTS)})")


def _signed_area(c: np.ndarray) -> np.ndarray:
    """Shoelace area (N,) px² of quadrilaterals c (N, 4, 2); > 0 for OpenCV's clockwise marker order."""
    x, y = c[..., 0], c[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y, -1)


def _inside(c: np.ndarray, width: int, height: int, margin: float = 1.0) -> np.ndarray:
    x, y = c[..., 0], c[..., 1]
    return (x >= -margin) & (x <= width + margin) & (y >= -margin) & (y <= height + margin)


def check_corners(samples: CalibrationSamples) -> None:
    """Refuse corners that are mirrored (x ↔ y swapped, or reversed order) or outside the image.

    A marker facing the camera always shows its corners clockwise in OpenCV's order (TL, TR, BR, BL,
    image y down); most samples counter-clockwise means the coordinates were swapped or reordered.
    """
    c = samples.corners
    w, h = samples.intrinsics.width, samples.intrinsics.height
    mirrored = _signed_area(c) < 0
    outside = ~_inside(c, w, h)
    swapped_inside = _inside(c[..., ::-1], w, h).all()
    if mirrored.mean() > 0.5:
        hint = ("x and y look swapped: with [x, y] exchanged every corner lies inside the image"
                if outside.any() and swapped_inside
                else "the coordinates look swapped ([y, x]) or listed in reverse order")
        raise CalibrationError(
            f"the marker corners run counter-clockwise (mirrored) in {int(mirrored.sum())} of {len(c)} samples: "
            f"{hint}; give [x, y] pixels in OpenCV's ArUco order (top-left, top-right, bottom-right, bottom-left)")
    if outside.any():
        k = int(outside.any(-1).sum())
        hint = "; with [x, y] exchanged they would fit" if swapped_inside else ""
        raise CalibrationError(f"marker corners outside the {w}×{h} image of the intrinsics in {k} samples{hint}: "
                               "check the intrinsics' resolution and the corner coordinates")


def merge_repeats(samples: CalibrationSamples, *, joint_tol_rad: float = 2 * TICK_RAD,
                  corner_tol_px: float = 1.0) -> tuple[CalibrationSamples, dict[str, list[str]]]:
    """Count repeated poses once: samples whose joints and corners all agree within the tolerances.

    A repeat carries the same encoder and kinematic errors as the first, so it adds no information
    about them; each group becomes one sample (mean joints and corners, the first one's name).
    Returns (samples without repeats, {kept name: [names merged into it]}).
    """
    q, c = samples.joints, samples.corners
    group = np.full(len(q), -1)
    reps: list[int] = []
    for i in range(len(q)):
        for r in reps:
            if np.abs(q[i] - q[r]).max() <= joint_tol_rad and np.abs(c[i] - c[r]).max() <= corner_tol_px:
                group[i] = r
                break
        else:
            group[i] = i
            reps.append(i)
    if len(reps) == len(q):
        return samples, {}
    merged = {samples.names[r]: [samples.names[i] for i in np.flatnonzero(group == r) if i != r] for r in reps}
    merged = {k: v for k, v in merged.items() if v}
    joints = np.array([q[group == r].mean(0) for r in reps])
    corners = np.array([c[group == r].mean(0) for r in reps])
    return CalibrationSamples(samples.intrinsics, samples.marker, joints, corners,
                              [samples.names[r] for r in reps], dict(samples.extra)), merged


def check_pose_diversity(T_base_ee: np.ndarray) -> None:
    """Refuse poses whose marker orientation barely changes or turns about one axis only.

    Args:
        T_base_ee: (N, 4, 4) FK of the marker link at the samples.
    """
    R = T_base_ee[:, :3, :3]
    rel = np.array([matrix_to_rotvec(R[0].T @ Ri) for Ri in R[1:]])
    spread = np.degrees(np.linalg.norm(rel, axis=1).max()) if len(rel) else 0.0
    if spread < 10.0:
        raise CalibrationError(
            f"degenerate poses: the marker's orientation changes by only {spread:.1f}° across the samples "
            "(pure translations); record poses that tilt and turn the wrist by 20° or more")
    sv = np.linalg.svd(rel, compute_uv=False)
    if np.degrees(sv[1]) < 3.0:
        raise CalibrationError(
            "degenerate poses: all orientation changes are about one axis; vary waist, wrist angle and "
            "wrist rotation together")
