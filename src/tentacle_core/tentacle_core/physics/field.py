"""The homogeneous field a forward model is solved at (docs/contract.md): in-plane strength and angle.

A one-axis lab gives a signed scalar ``field_tesla`` along -y; a 2- or 3-axis coil gives a vector.
Every model takes either: a plain number means angle 0 (the one-axis scalar), a :class:`FieldVector`
carries the angle (counter-clockwise about +z from -y; 90 deg points along +x) and the out-of-plane
component z.

**What a field angle does to a planar rod.** In the deformed pose the magnetisation of a core points
at theta + phi from -y (theta the tangent angle, phi fixed in the material) and the field at alpha,
so the magnetic energy density is -m |B| cos(theta + phi - alpha): it depends on phi and alpha only
through phi - alpha, and gravity depends on theta alone. A field at angle alpha acting on the
magnetisation phi is therefore exactly the one-axis field acting on phi - alpha, with gravity on
and the clamp where it is (not a rotated problem: the shape is the same, not rotated). A negative
scalar is the angle pi: dx(phi, -B) = dx(phi + pi, B). In a continuum (fem2d, fem3d) the identity
holds up to the strain of the magnetised material (F Br . B with F = R U, U not isotropic), which is
why those models take the vector components directly and serve as the independent check.

**Out of plane.** A planar model cannot feel B_z; it reports the component it ignored and refuses
a field whose out-of-plane part exceeds :data:`MAX_OUT_OF_PLANE_FRACTION` of its magnitude: that
part twists and bends the rod out of the camera's plane by an amount of the order of that fraction
of the in-plane deflection, which none of the planar answers would show.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tentacle_core.physics.base import InputError

#: out-of-plane field / total field above which a request is refused (5 %: the unseen out-of-plane
#: deflection is of that order of the in-plane one, the in-plane shape changes at its square, 0.25 %)
MAX_OUT_OF_PLANE_FRACTION = 0.05


@dataclass(frozen=True)
class FieldVector:
    """A homogeneous field in ``tentacle_base``.

    Attributes:
        tesla: signed in-plane strength along the direction at ``angle_rad`` (the one-axis scalar
            when the angle is 0).
        angle_rad: direction of positive ``tesla``, counter-clockwise about +z from -y.
        out_of_plane_tesla: the z component (ignored by planar models, see the module docstring).
    """

    tesla: float
    angle_rad: float = 0.0
    out_of_plane_tesla: float = 0.0

    @classmethod
    def from_components(cls, bx_tesla: float, by_tesla: float, bz_tesla: float = 0.0) -> FieldVector:
        """The field (Bx, By, Bz) in ``tentacle_base``; (0, -B, 0) is the scalar B at angle 0."""
        return cls(float(math.hypot(bx_tesla, by_tesla)), float(math.atan2(bx_tesla, -by_tesla)), float(bz_tesla))

    @property
    def components_tesla(self) -> np.ndarray:
        """(Bx, By, Bz) in ``tentacle_base``."""
        return np.array(
            [self.tesla * math.sin(self.angle_rad), -self.tesla * math.cos(self.angle_rad), self.out_of_plane_tesla]
        )

    @property
    def in_plane_tesla(self) -> float:
        """|B| in the x-y plane."""
        return abs(self.tesla)

    @property
    def is_one_axis(self) -> bool:
        """The one-axis scalar case: along -y, nothing out of plane."""
        return self.angle_rad == 0.0 and self.out_of_plane_tesla == 0.0

    def scaled(self, factor: float) -> FieldVector:
        """The same direction, ``factor`` times as strong."""
        return FieldVector(self.tesla * factor, self.angle_rad, self.out_of_plane_tesla * factor)

    def equivalent_phi(self, phi_rad: np.ndarray) -> np.ndarray:
        """Magnetisation angles that feel the one-axis field ``tesla`` as ``phi_rad`` feels this one."""
        return np.asarray(phi_rad, dtype=float) - self.angle_rad

    def describe(self) -> dict[str, float]:
        """The numbers a result reports (the ignored out-of-plane part included)."""
        return {
            "field_tesla": self.tesla,
            "field_angle_rad": self.angle_rad,
            "out_of_plane_field_tesla": self.out_of_plane_tesla,
        }


#: what every model accepts as its field argument
FieldLike = float | int | np.floating | FieldVector


def as_field(field: FieldLike, max_out_of_plane_fraction: float = MAX_OUT_OF_PLANE_FRACTION) -> FieldVector:
    """A validated :class:`FieldVector` (a number is the one-axis scalar).

    Raises:
        InputError: not a number, NaN or inf, or an out-of-plane part above the allowed fraction.
    """
    if isinstance(field, FieldVector):
        values = (field.tesla, field.angle_rad, field.out_of_plane_tesla)
        if any(isinstance(v, (str, bytes, bool, np.bool_)) for v in values):
            raise InputError(f"field components must be numbers, got {field!r}")
        try:
            tesla, angle, bz = (float(v) for v in values)
        except (TypeError, ValueError) as exc:
            raise InputError(f"field components must be numbers, got {field!r}") from exc
    elif isinstance(field, (str, bytes, bool, np.bool_)):
        raise InputError(f"field must be a number or a FieldVector, got {field!r}")
    else:
        try:
            tesla, angle, bz = float(field), 0.0, 0.0
        except (TypeError, ValueError) as exc:
            raise InputError(f"field must be a number or a FieldVector, got {field!r}") from exc
    if not all(math.isfinite(v) for v in (tesla, angle, bz)):
        raise InputError("field must be finite (got NaN or inf in strength, angle or out-of-plane part)")
    total = math.hypot(tesla, bz)
    if bz != 0.0 and abs(bz) > max_out_of_plane_fraction * total:
        raise InputError(
            f"out-of-plane field {bz * 1e3:.3g} mT is {abs(bz) / total:.1%} of the field (limit "
            f"{max_out_of_plane_fraction:.0%}): the planar models cannot represent it"
        )
    return FieldVector(tesla, angle, bz)
