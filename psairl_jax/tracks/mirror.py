"""Mirror symmetry of recordings: a school reflected left-right is an equally valid school.

    signs = mirror_signs(n_neighbours)             # [D]: +1 or -1 per observation feature
    demos2 = mirror_demos(demos, n_neighbours)      # the episodes, then their mirror images (M -> 2 M)

The reflection is y -> -y of the world (headings phi -> -phi, turning rates omega -> -omega). In
the arena's observation (envs/arena.py; 8 K + 5 features) a neighbour row (envs/neighbours.py,
eq. 14) is [d/R, cos phi_ij, sin phi_ij, cos theta_ij, sin theta_ij, dv_x, dv_y, valid]: bearings
change sign, so their sines flip and their cosines do not, and the velocity difference is in world
coordinates, so its y component flips. The own features [v / v_max, omega / omega_max, d_wall,
cos beta, sin beta] flip omega and the sine of the wall's bearing. Distances, speeds and validity
do not change. The reflected tank is the mirror image of the real one, and the wall features are
egocentric, so a reflected transition is one the reflected school could have made.
Axes: M episodes, T steps, N agents, D = 8 K + 5 features.
"""

from __future__ import annotations

import dataclasses

import numpy as np

NEIGHBOUR_FLIPS = (2, 4, 6)  # sin phi_ij, sin theta_ij, dv_y of each eq. 14 row
OWN_FLIPS = (1, 4)  # omega / omega_max, sin beta (the wall's bearing)
OWN_FEATURES = 5


def mirror_signs(n_neighbours: int) -> np.ndarray:
    """[8 K + 5] float32: -1 on the features that change sign under y -> -y, +1 elsewhere."""
    s = np.ones(8 * n_neighbours + OWN_FEATURES, np.float32)
    for k in range(n_neighbours):
        s[[8 * k + i for i in NEIGHBOUR_FLIPS]] = -1.0
    s[[8 * n_neighbours + i for i in OWN_FLIPS]] = -1.0
    return s


def mirror_observations(obs, n_neighbours: int) -> np.ndarray:
    """Observations [..., 8 K + 5] of the reflected school (padded and masked rows stay zero)."""
    obs = np.asarray(obs)
    if obs.shape[-1] != 8 * n_neighbours + OWN_FEATURES:
        raise ValueError(f"observations have {obs.shape[-1]} features, not the 8 K + 5 = {8 * n_neighbours + 5}")
    return obs * mirror_signs(n_neighbours).astype(obs.dtype)


def mirror_actions(actions) -> np.ndarray:
    """Actions [..., 2] = (v, omega) of the reflected school: (v, -omega)."""
    a = np.array(actions)
    a[..., 1] = -a[..., 1]
    return a


def mirror_states(states) -> np.ndarray:
    """States [..., 4] = (x, y, phi, v) of the reflected school: (x, -y, -phi, v)."""
    s = np.array(states)
    s[..., 1], s[..., 2] = -s[..., 1], -s[..., 2]
    return s


def mirror_demos(demos, n_neighbours: int):
    """Demonstrations [M, ...] -> [2 M, ...]: the episodes, then their reflections (same mask and
    truncations; meta marks mirrored = True). Doubles the transitions and removes any left/right bias."""
    f32 = lambda x: x.astype(np.float32)  # noqa: E731
    mask = None if demos.mask is None else np.concatenate([demos.mask, demos.mask])
    return dataclasses.replace(
        demos,
        obs=f32(np.concatenate([demos.obs, mirror_observations(demos.obs, n_neighbours)])),
        actions=f32(np.concatenate([demos.actions, mirror_actions(demos.actions)])),
        next_obs=f32(np.concatenate([demos.next_obs, mirror_observations(demos.next_obs, n_neighbours)])),
        states=f32(np.concatenate([demos.states, mirror_states(demos.states)])),
        truncated=np.concatenate([demos.truncated, demos.truncated]),
        meta={**demos.meta, "mirrored": True},
        mask=mask,
    )
