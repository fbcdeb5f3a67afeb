"""Procedural scene families: each module's `generate(seed) -> Layout` is deterministic in seed.

`hall` and `building` are the indoor layouts users bring (issue 17: ceilings, narrow doors,
decks, ramps, rotated partitions, clutter); the `*_large` entries are the paper-scale variants
(a multi-level garage, an office building, a >= 5 km tunnel network).
"""

from wolf_sim.scenes.families import (
    building,
    cave,
    garage,
    hall,
    mixed,
    office,
    pillars,
    tunnel,
    warehouse,
)

GENERATORS = {
    "garage": garage.generate,
    "office": office.generate,
    "tunnel": tunnel.generate,
    "warehouse": warehouse.generate,
    "pillars": pillars.generate,
    "cave": cave.generate,
    "mixed": mixed.generate,
    "hall": hall.generate,
    "building": building.generate,
    "garage_levels": garage.generate_levels,
    "building_large": building.generate_large,
    "tunnel_large": tunnel.generate_large,
}

__all__ = [
    "GENERATORS",
    "building",
    "cave",
    "garage",
    "hall",
    "mixed",
    "office",
    "pillars",
    "tunnel",
    "warehouse",
]
