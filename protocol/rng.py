"""Every random stream of a game, by name: which seed feeds what (docs/architecture.md rules 7 and 11).

A game is seeded by the scenario's ``game.seed`` and the run seed. Each consumer of
randomness draws from its own stream, derived here and nowhere else, so that what one
component draws never shifts what another sees:

================  ==============================================  =======================================
stream            numpy seed                                      feeds
================  ==============================================  =======================================
``target j``      ``SeedSequence([gs, seed], spawn_key=(2, j))``  target j's entry edge, entry point,
                                                                  heading, speed and every maneuver
``arrivals``      ``SeedSequence([gs, seed], spawn_key=(3,))``    the Poisson arrival times of targets
``world``         ``SeedSequence([gs, seed], spawn_key=(1,))``    sim.world.World, which spawns it into
                                                                  (motion: unused by games, sensing:
                                                                  detections, noise, clutter)
``agent i``       ``[gs, seed, 7919, i]``                         sensor i's own draws (random strategy)
``deployment``    ``[gs, 22]``                                    X0* multistart layouts (eq. 22); no run
                                                                  seed: X0* depends on the scenario alone
================  ==============================================  =======================================

``gs`` is ``scenario.game.seed``. One stream per target makes seeds *paired*: for a given
seed a target's path is a function of its own stream and the obstacles only, the same
under every strategy until its capture or escape, whatever the sensors do. The salts
7919 and 22 and the world's spawn key ``(1,)`` are the values the project used before
the streams were named, kept so that agents, X0* and sensing draw what they drew.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "AGENT_SALT",
    "DEPLOYMENT_SALT",
    "SPAWN_KEY_ARRIVALS",
    "SPAWN_KEY_TARGETS",
    "SPAWN_KEY_WORLD",
    "agent_stream",
    "arrival_stream",
    "deployment_stream",
    "target_stream",
    "world_stream",
]

AGENT_SALT = 7919       # a prime, appended to (gs, seed) for agent streams
DEPLOYMENT_SALT = 22    # appended to gs for the X0* multistart
SPAWN_KEY_WORLD = 1     # spawn key (1,) of the game root: the world (sensing)
SPAWN_KEY_TARGETS = 2   # spawn key (2, j): target j
SPAWN_KEY_ARRIVALS = 3  # spawn key (3,): arrival times


def _game_entropy(scenario_seed: int, run_seed: int) -> list[int]:
    return [int(scenario_seed), int(run_seed)]


def target_stream(scenario_seed: int, run_seed: int, target_id: int) -> np.random.Generator:
    """Target ``target_id``'s own stream: its spawn draws, then its maneuvers."""
    ss = np.random.SeedSequence(_game_entropy(scenario_seed, run_seed), spawn_key=(SPAWN_KEY_TARGETS, int(target_id)))
    return np.random.default_rng(ss)


def arrival_stream(scenario_seed: int, run_seed: int) -> np.random.Generator:
    """Inter-arrival gaps of the targets' Poisson arrival process."""
    ss = np.random.SeedSequence(_game_entropy(scenario_seed, run_seed), spawn_key=(SPAWN_KEY_ARRIVALS,))
    return np.random.default_rng(ss)


def world_stream(scenario_seed: int, run_seed: int) -> np.random.Generator:
    """The world's generator (sim.world.World spawns it into motion and sensing)."""
    ss = np.random.SeedSequence(_game_entropy(scenario_seed, run_seed), spawn_key=(SPAWN_KEY_WORLD,))
    return np.random.default_rng(ss)


def agent_stream(scenario_seed: int, run_seed: int, sensor_id: int) -> np.random.Generator:
    """Sensor ``sensor_id``'s agent: its own draws (e.g. the random strategy's goals)."""
    return np.random.default_rng([int(scenario_seed), int(run_seed), AGENT_SALT, int(sensor_id)])


def deployment_stream(scenario_seed: int) -> np.random.Generator:
    """The multistart layouts of X0* (eq. 22): the scenario's seed only."""
    return np.random.default_rng([int(scenario_seed), DEPLOYMENT_SALT])
