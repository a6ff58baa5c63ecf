"""Rendezvous reward split: each agent's share of eq. 11 against hand-computed distances, and the
team reward (the score) as their exact mean."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax.envs import make
from psairl_jax.envs.rendezvous import mean_pair_distance, pair_distance_shares
from psairl_jax.envs.swarm import EnvState


def _state(pos):
    n = len(pos)
    return EnvState(jnp.asarray(pos, jnp.float32), jnp.zeros(n), jnp.zeros(n), jnp.zeros(n), jnp.asarray(0))


def test_each_agent_receives_its_own_mean_clipped_distance_and_the_team_their_mean():
    # agents at (0,0), (30,40), (90,0) with R = 70: d01 = 50, d02 = 90 -> 70, d12 = sqrt(60^2+40^2) = 72.1 -> 70
    pos = [[0.0, 0.0], [30.0, 40.0], [90.0, 0.0]]
    shares = np.asarray(pair_distance_shares(jnp.asarray(pos), 70.0, 100.0, "walls"))
    np.testing.assert_allclose(shares, [(50 + 70) / 2 / 70, (50 + 70) / 2 / 70, (70 + 70) / 2 / 70], rtol=1e-6)
    np.testing.assert_allclose(
        float(mean_pair_distance(jnp.asarray(pos), 70.0, 100.0, "walls")), (50 + 70 + 70) / 3 / 70, rtol=1e-6
    )

    action = jnp.array([[10.0, 0.0], [0.0, jnp.pi], [5.0, -jnp.pi / 2]])
    env_a, params = make("rendezvous", n_agents=3, reward_split="agent")
    env_t, _ = make("rendezvous", n_agents=3)
    r_agent = np.asarray(env_a.reward(_state(pos), action, params))
    r_team = np.asarray(env_t.reward(_state(pos), action, params))
    own_cost = 0.001 * np.array([(1 + 0) / 2, (0 + 1) / 2, (0.25 + 0.25) / 2])
    np.testing.assert_allclose(r_agent, -shares - own_cost, rtol=1e-6)
    np.testing.assert_allclose(r_team, np.full(3, np.mean(r_agent)), rtol=1e-6)


def test_the_split_does_not_change_the_episode_score():
    from psairl_jax.evaluate import expert_act
    from psairl_jax.rollout import score_episodes

    key = jax.random.key(3)
    scores = []
    for split in ("team", "agent"):
        env, params = make("rendezvous", n_agents=5, max_steps=20, reward_split=split)
        scores.append(np.asarray(score_episodes(env, params, expert_act(env, params), key, 2)))
    np.testing.assert_allclose(scores[0], scores[1], rtol=1e-5)


def test_reward_split_is_a_rendezvous_setting_with_two_values():
    with pytest.raises(ValueError, match="reward_split must be one of team, agent"):
        make("rendezvous", reward_split="pairs")
    with pytest.raises(ValueError, match="unknown environment setting"):
        make("vicsek", reward_split="agent")
