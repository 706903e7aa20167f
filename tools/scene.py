"""The 3D scene of a run as the rerun recordings draw it (tools.rrd, tools.live): the hull,
its hydroplanes at their angles, and the sea surface along the hull.

Frame: x forward along the hull (ft, 0 at mid-length), y to starboard, z up, 0 at the
mean surface; the hull moves with the frame, so the sea passes it.

- The hull is a body of revolution of the thesis's length L = 286 ft whose volume is
  the thesis's displacement, 7.6e4 ft^3 (the data of (2.4)): an elliptic nose over
  the first ``NOSE_FRACTION`` of the length, a cylinder, and a parabolic tail over the
  last ``TAIL_FRACTION``; its diameter follows from the volume (``hull_radius_ft``,
  20.4 ft). The thesis gives no more of the shape: the nose, tail, sail and plane
  sizes and positions are display choices (``HullShape``).
- Each plane is a flat plate rotated about the y axis by its true angle (the plant's
  truth), leading edge down where the plane pushes the hull down (the sign of its
  heave entry in B of (2.4)), so that what it does shows.
- The sea surface is the wave field the plant draws (plant_sim.waves, from the run's
  plant.toml, the same seeds) along the hull: at heading phi (180 deg: head seas),
  eta(x, t) = sum A_i sin(w_e,i t - s_i k_i cos(phi) x + phase_i), s_i the sign of
  w_i - k_i U cos(phi) (the plant's w_e,i is its absolute value), the
  elevation (2.9) at x ahead of the point the plant evaluates it at (eta(0, t) is the
  truth's ``elevation_ft``), cross-faded between scheduled seas as the plant does.
  Without the run's sea (no [plant] table), a flat surface at the elevation the hull
  meets.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from autopilot import vehicle
from vehicles import THESIS_SUBMARINE

Array = NDArray[np.float64]

#: The thesis's length and displacement volume (the data of (2.4)).
HULL_LENGTH_FT: Final = 286.0
DISPLACEMENT_FT3: Final = 7.6e4
NOSE_FRACTION: Final = 0.15
TAIL_FRACTION: Final = 0.30
#: Stations along the hull and around it (the mesh's resolution).
_STATIONS: Final = 61
_AROUND: Final = 24
#: Points of the sea surface along x, and its half-width across (in hull radii).
SURFACE_POINTS: Final = 121
SURFACE_HALF_WIDTH_RADII: Final = 4.0
#: The surface reaches one hull length either side of mid-length.
SURFACE_HALF_LENGTH_FT: Final = HULL_LENGTH_FT


def _profile(s: Array) -> Array:
    """Radius / maximum radius at s = x / L + 1/2 in [0, 1] (0: the stern, 1: the bow)."""
    r = np.ones_like(s)
    nose = s > 1.0 - NOSE_FRACTION
    u = (s[nose] - (1.0 - NOSE_FRACTION)) / NOSE_FRACTION
    r[nose] = np.sqrt(np.clip(1.0 - u * u, 0.0, 1.0))
    tail = s < TAIL_FRACTION
    v = (TAIL_FRACTION - s[tail]) / TAIL_FRACTION
    r[tail] = 1.0 - v * v
    return r


def hull_radius_ft() -> float:
    """The largest radius (ft) at which the profile's volume is the displacement."""
    s = np.linspace(0.0, 1.0, 20001)
    fullness = float(np.trapezoid(_profile(s) ** 2, s))
    return float(np.sqrt(DISPLACEMENT_FT3 / (np.pi * HULL_LENGTH_FT * fullness)))


@dataclass(frozen=True)
class HullShape:
    """The drawn boat (ft): the hull, a sail, and the two planes (display choices beyond
    the thesis's L and volume)."""

    length_ft: float = HULL_LENGTH_FT
    radius_ft: float = 0.0  # 0: from the displacement (hull_radius_ft)
    bow_plane_x_ft: float = 0.30 * HULL_LENGTH_FT
    stern_plane_x_ft: float = -0.46 * HULL_LENGTH_FT
    plane_chord_ft: float = 12.0
    plane_thickness_ft: float = 1.0
    sail_x_ft: float = 0.22 * HULL_LENGTH_FT
    sail_length_ft: float = 30.0

    @property
    def radius(self) -> float:
        return self.radius_ft or hull_radius_ft()

    def plane_span_ft(self, x_ft: float) -> float:
        """Tip to tip: the hull's diameter there and a radius beyond each side."""
        s = np.array([x_ft / self.length_ft + 0.5])
        return float(2.0 * self.radius * (_profile(s)[0] + 1.0))


def hull_mesh(shape: HullShape) -> tuple[Array, NDArray[np.uint32]]:
    """(vertices n x 3, triangles m x 3) of the hull's surface of revolution, closed at
    both ends by its own profile (radius 0 at the nose)."""
    s = np.linspace(0.0, 1.0, _STATIONS)
    x = (s - 0.5) * shape.length_ft
    r = _profile(s) * shape.radius
    phi = np.linspace(0.0, 2.0 * np.pi, _AROUND, endpoint=False)
    vertices = np.stack(
        [
            np.repeat(x, _AROUND),
            np.outer(r, np.cos(phi)).ravel(),
            np.outer(r, np.sin(phi)).ravel(),
        ],
        axis=1,
    )
    i, j = np.meshgrid(np.arange(_STATIONS - 1), np.arange(_AROUND), indexing="ij")
    a = i * _AROUND + j
    b = i * _AROUND + (j + 1) % _AROUND
    c, d = a + _AROUND, b + _AROUND
    triangles = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return vertices, triangles.astype(np.uint32)


def sail_box(shape: HullShape) -> tuple[Array, Array]:
    """(centre, half sizes) of the sail on the hull's top."""
    height = 0.8 * shape.radius
    centre = np.array([shape.sail_x_ft, 0.0, shape.radius + height / 2 - 1.0])
    return centre, np.array([shape.sail_length_ft / 2, 2.5, height / 2])


#: Which way each plane leans for a positive angle: the sign of its heave entry in B.
PLANE_SIGN: Final = {
    "bow": float(np.sign(THESIS_SUBMARINE.B[vehicle.W, vehicle.BOW])),
    "stern": float(np.sign(THESIS_SUBMARINE.B[vehicle.W, vehicle.STERN])),
}


def plane_quaternions(plane: str, angle_rad: Array) -> Array:
    """xyzw quaternions that turn the plate about +y by the plane's angle: a positive
    angle about +y puts the leading edge (+x) down, as for a plane pushing down (w > 0)."""
    half = PLANE_SIGN[plane] * np.asarray(angle_rad, dtype=float) / 2.0
    zeros = np.zeros(half.size)
    return np.column_stack([zeros, np.sin(half), zeros, np.cos(half)])


def pitch_quaternions(theta_rad: Array) -> Array:
    """xyzw quaternions of the hull's pitch: positive pitch is bow up, -theta about +y."""
    half = -np.asarray(theta_rad, dtype=float) / 2.0
    zeros = np.zeros(half.size)
    return np.column_stack([zeros, np.sin(half), zeros, np.cos(half)])


# -- the sea ------------------------------------------------------------------------------------
SurfaceField = Callable[[float, Array], Array]


def sea_along_hull(plant_table: Mapping[str, Any] | None) -> SurfaceField | None:
    """eta(t, x) (ft) of the run's sea along the hull (module docstring), from the plant's
    configuration table (plant.toml's [plant]); None if there is none."""
    if not plant_table:
        return None
    from plant_sim.plant import truth_sea
    from plant_sim.runtime import load_plant_config
    from plant_sim.waves import SeaSchedule
    from vehicles import load_vehicle

    plant = load_plant_config(plant_table)
    truth = plant.truth_vehicle()
    sea = truth_sea(plant.sea, load_vehicle(plant.vehicle), truth)  # as plant_sim.plant meets it
    schedule = SeaSchedule.from_config(sea, truth)
    fields = [loads.field for loads in schedule.loads]  # type: ignore[attr-defined]
    wavenumbers = []
    for field, event in zip(fields, sea.events, strict=True):
        k = field.wavenumber_per_ft
        cos_phi = np.cos(event.sea.heading_rad)
        # w_e is |w - k U cos(phi)|: where the signed one is negative (a following sea
        # overtaken) the plant's phase runs the other way, and so does x's.
        sign = np.sign(field.omega - k * event.sea.speed_ft_s * cos_phi)
        wavenumbers.append(-k * cos_phi * np.where(sign == 0.0, 1.0, sign))

    def eta(t: float, x: Array) -> Array:
        k, alpha = schedule.weights(np.array([t]))
        out = np.zeros(np.shape(x))
        for j, (field, kx) in enumerate(zip(fields, wavenumbers, strict=True)):
            weight = (alpha[0] if k[0] == j else 0.0) + (1.0 - alpha[0] if k[0] == j + 1 else 0.0)
            if weight == 0.0 or field.omega.size == 0:
                continue
            arg = t * field.omega_e + field.phase + np.multiply.outer(x, kx)
            out = out + weight * (np.sin(arg) @ field.amplitude_ft)
        return out

    return eta


def surface_x_ft() -> Array:
    return np.linspace(-SURFACE_HALF_LENGTH_FT, SURFACE_HALF_LENGTH_FT, SURFACE_POINTS)


def surface_triangles() -> NDArray[np.uint32]:
    """The surface ribbon's triangles: vertices 2i (port) and 2i + 1 (starboard) at x_i."""
    i = np.arange(SURFACE_POINTS - 1)
    a, b, c, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
    return np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)]).astype(np.uint32)


def surface_vertices(elevation_ft: Array, half_width_ft: float) -> Array:
    """The ribbon's vertices for the elevations along ``surface_x_ft``."""
    x = surface_x_ft()
    vertices = np.empty((2 * x.size, 3))
    vertices[0::2] = np.column_stack([x, np.full(x.size, -half_width_ft), elevation_ft])
    vertices[1::2] = np.column_stack([x, np.full(x.size, half_width_ft), elevation_ft])
    return vertices
