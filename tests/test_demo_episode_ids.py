"""Episode ids of the flattened demonstrations line up with `flat()`, mask or not (BC's split uses them)."""

import dataclasses

import numpy as np
from test_demos import make_demos


def test_episode_ids_follow_the_flat_rows_without_a_mask():
    demos = make_demos(m=3, t=2, n=2)
    ids = demos.flat_episode_ids()
    assert ids.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2]
    # each row's episode is where its observation came from
    obs, _, _ = demos.flat()
    for row, ep in enumerate(ids):
        assert np.array_equal(obs[row], demos.obs[ep].reshape(-1, demos.obs_size)[row % 4])


def test_masked_rows_leave_out_their_episode_ids_too():
    demos = make_demos(m=2, t=2, n=2)
    mask = np.ones((2, 2, 2), bool)
    mask[0, 1, 0] = False  # episode 0 loses one row, episode 1 loses both agents at t = 0
    mask[1, 0, :] = False
    masked = dataclasses.replace(demos, mask=mask)
    obs, _, _ = masked.flat()
    ids = masked.flat_episode_ids()
    assert len(ids) == len(obs) == 5
    assert ids.tolist() == [0, 0, 0, 1, 1]
