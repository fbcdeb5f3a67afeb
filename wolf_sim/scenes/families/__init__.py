"""Procedural scene families: each module's `generate(seed) -> Layout` is deterministic in seed."""

from wolf_sim.scenes.families import cave, garage, mixed, office, pillars, tunnel, warehouse

GENERATORS = {
    "garage": garage.generate,
    "office": office.generate,
    "tunnel": tunnel.generate,
    "warehouse": warehouse.generate,
    "pillars": pillars.generate,
    "cave": cave.generate,
    "mixed": mixed.generate,
}

__all__ = ["GENERATORS", "cave", "garage", "mixed", "office", "pillars", "tunnel", "warehouse"]
