"""Synthetic observations for the model tests: random ones, and consistent road scenes with futures."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.observation import ObservationConfig, observation_space
from envs.scene import HISTORY_FRAMES, AgentClass, Command, MapElementType

DT = 0.5
DEFAULT = ObservationConfig()


def empty_observation(config: ObservationConfig = DEFAULT) -> dict[str, np.ndarray]:
    space = observation_space(config)
    return {k: np.zeros(v.shape, np.float32) for k, v in space.spaces.items()}


def random_observation(
    rng: np.random.Generator, n_agents: int = 6, n_map: int = 8, config: ObservationConfig = DEFAULT
) -> dict[str, np.ndarray]:
    """Real entries first (as the env does), padding all zero, masks set."""
    o = empty_observation(config)
    n_agents = min(n_agents, config.max_agents)
    n_map = min(n_map, config.max_map_elements)
    a = o["agents"]
    a[:n_agents, 0:2] = rng.uniform(-40, 40, (n_agents, 2))
    a[:n_agents, 2] = rng.uniform(-np.pi, np.pi, n_agents)
    a[:n_agents, 3] = rng.uniform(3.5, 5.5, n_agents)
    a[:n_agents, 4] = rng.uniform(1.6, 2.2, n_agents)
    a[:n_agents, 5:7] = rng.normal(0, 4, (n_agents, 2))
    a[:n_agents, 7] = rng.integers(0, len(AgentClass), n_agents)
    o["agent_ids"][:n_agents] = rng.choice(np.arange(1, 1000), n_agents, replace=False)
    o["agents_mask"][:n_agents] = 1.0
    p = config.points_per_element
    start = rng.uniform(-35, 35, (n_map, 1, 2))
    heading = rng.uniform(-np.pi, np.pi, (n_map, 1))
    s = np.linspace(0, 30, p)[None]
    o["map_points"][:n_map, :, 0] = start[..., 0] + s * np.cos(heading)
    o["map_points"][:n_map, :, 1] = start[..., 1] + s * np.sin(heading)
    o["map_types"][:n_map] = rng.integers(0, len(MapElementType), n_map)
    o["map_traffic_lights"][:n_map] = rng.integers(0, 4, n_map)
    o["map_mask"][:n_map] = 1.0
    o["command"][rng.integers(0, 3)] = 1.0
    speed = rng.uniform(2, 15)
    t = np.arange(-HISTORY_FRAMES, 0) * DT
    o["ego_history"][:, 0] = speed * t
    o["ego_history"][:, 3] = speed
    o["ego_history_mask"][:] = 1.0
    o["ego_status"][:] = [speed, 0.3, 0.01, 4.6, 1.9]
    o["speed_limit"][:] = 20.0
    return o


@dataclass
class SceneSample:
    obs: dict[str, np.ndarray]
    ego_future: np.ndarray  # (6, 2)
    agent_futures: np.ndarray  # (A, 12, 2)
    agent_future_mask: np.ndarray  # (A, 12)


def sample_targets(samples: list[SceneSample], batch: dict, config):
    """`sparsead.targets.Targets` of stacked samples (`batch` = their stacked observations)."""
    import torch

    from sparsead.targets import targets_from_observation

    return targets_from_observation(
        batch, config,
        ego_future=torch.as_tensor(np.stack([s.ego_future for s in samples])),
        agent_futures=torch.as_tensor(np.stack([s.agent_futures for s in samples])),
        agent_future_valid=torch.as_tensor(np.stack([s.agent_future_mask for s in samples])) > 0.5,
    )


def _arc(s: np.ndarray, kappa: float, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (..., 2) and headings at arclength s on a constant-curvature lane, lateral offset."""
    th = kappa * s
    if abs(kappa) < 1e-6:
        x, y = s, np.zeros_like(s)
    else:
        x, y = np.sin(th) / kappa, (1 - np.cos(th)) / kappa
    return np.stack([x - offset * np.sin(th), y + offset * np.cos(th)], -1), th


def road_scene(rng: np.random.Generator, config: ObservationConfig = DEFAULT, n_agents: int = 5) -> SceneSample:
    """Three lanes of constant curvature; the ego on the middle lane follows a lead vehicle at its
    own speed (time gap 1.5 s + 5 m), so the plan can be read from the scene; other agents on
    random lanes. Positions, histories and futures are all consistent."""
    o = empty_observation(config)
    kappa = float(rng.uniform(-0.015, 0.015))
    v = float(rng.uniform(3.0, 14.0))
    lane_w = 3.5
    p = config.points_per_element
    s_pts = np.linspace(-30.0, 45.0, p)
    elements = [(MapElementType.CENTERLINE, off) for off in (-lane_w, 0.0, lane_w)]
    elements += [(MapElementType.DIVIDER, off) for off in (-lane_w / 2, lane_w / 2)]
    elements += [(MapElementType.BOUNDARY, off) for off in (-1.5 * lane_w, 1.5 * lane_w)]
    for i, (typ, off) in enumerate(elements):
        o["map_points"][i] = _arc(s_pts, kappa, off)[0]
        o["map_types"][i] = typ
        o["map_mask"][i] = 1.0
    t_f = np.arange(1, 13) * DT
    ego_future = _arc(v * t_f[:6], kappa, 0.0)[0]
    t_h = np.arange(-HISTORY_FRAMES, 0) * DT
    hx, hth = _arc(v * t_h, kappa, 0.0)
    o["ego_history"][:, 0:2] = hx
    o["ego_history"][:, 2] = hth
    o["ego_history"][:, 3] = v
    o["ego_history_mask"][:] = 1.0
    o["ego_status"][:] = [v, 0.0, v * kappa, 4.6, 1.9]
    o["speed_limit"][:] = 20.0
    cmd = Command.LEFT if kappa > 0.008 else Command.RIGHT if kappa < -0.008 else Command.STRAIGHT
    o["command"][int(cmd)] = 1.0
    a = config.max_agents
    agent_futures = np.zeros((a, 12, 2), np.float32)
    mask = np.zeros((a, 12), np.float32)
    order = []
    for j in range(n_agents):
        if j == 0:  # the lead vehicle
            off, s0, u = 0.0, 5.0 + 1.5 * v, v
        else:
            off = float(rng.choice([-lane_w, lane_w]))
            s0 = float(rng.uniform(-25, 40))
            u = float(rng.uniform(0.0, 14.0))
        xy, th = _arc(np.array([s0]), kappa, off)
        fut = _arc(s0 + u * t_f, kappa, off)[0]
        order.append((np.linalg.norm(xy[0]), xy[0], th[0], u, fut, off, s0))
    order.sort(key=lambda r: r[0])
    for j, (_, xy, th, u, fut, off, s0) in enumerate(order):
        o["agents"][j] = [xy[0], xy[1], th, 4.5, 1.9, u * np.cos(th), u * np.sin(th), AgentClass.VEHICLE]
        o["agent_ids"][j] = 10 + j
        o["agents_mask"][j] = 1.0
        hxy, hth = _arc(s0 + u * t_h, kappa, off)
        o["agent_history"][j, :, 0:2] = hxy
        o["agent_history"][j, :, 2] = hth
        o["agent_history_mask"][j] = 1.0
        agent_futures[j] = fut
        mask[j] = 1.0
    o["route"][:] = _arc(np.arange(config.route_points) * config.route_spacing_m, kappa, 0.0)[0]
    return SceneSample(o, ego_future.astype(np.float32), agent_futures, mask)
