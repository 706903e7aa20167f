"""Vehicle descriptions as data (one TOML per vehicle), read by both processes."""

from vehicles.description import (
    BOW,
    STERN,
    TANK,
    THETA,
    H,
    Q,
    Vehicle,
    W,
    depth_rate,
    load_vehicle,
)

#: The vehicle a plant simulates unless told otherwise.
DEFAULT_VEHICLE = "thesis_submarine"
#: The thesis's submarine (vehicles/thesis_submarine.toml).
THESIS_SUBMARINE: Vehicle = load_vehicle(DEFAULT_VEHICLE)

__all__ = [
    "BOW",
    "DEFAULT_VEHICLE",
    "STERN",
    "TANK",
    "THESIS_SUBMARINE",
    "THETA",
    "H",
    "Q",
    "Vehicle",
    "W",
    "depth_rate",
    "load_vehicle",
]
