"""Simulator backends behind one Gymnasium environment, and the scene contract they emit.

Importing this package registers one Gymnasium id per scenario family, e.g.
`gymnasium.make("sparsead/Highway-v0")`; pass `scenario=` to pick another variant of the family.
"""

from __future__ import annotations

import gymnasium as gym


def env_id(family: str) -> str:
    """'sumo-merge' -> 'sparsead/SumoMerge-v0'."""
    return "sparsead/" + "".join(part.capitalize() for part in family.split("-")) + "-v0"


def register_envs() -> dict[str, str]:
    """Register an id per family (its default scenario: the one named like the family, else the first)."""
    from scenarios.catalog import all_scenarios

    by_family: dict[str, str] = {}
    for name, spec in sorted(all_scenarios().items()):
        if spec.family not in by_family or name == spec.family:
            by_family[spec.family] = name
    ids = {}
    for family, scenario in sorted(by_family.items()):
        ids[env_id(family)] = scenario
        if env_id(family) not in gym.registry:
            gym.register(id=env_id(family), entry_point="envs.env:ClosedLoopEnv", kwargs={"scenario": scenario},
                         disable_env_checker=True)
    return ids


REGISTERED_IDS = register_envs()
