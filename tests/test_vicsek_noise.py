"""The Vicsek rule's angular noise (eq. 12): xi ~ U[-eta/2, eta/2], one draw per agent and step."""

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax.envs import make
from psairl_jax.envs.swarm import wrap_angle


def test_the_rule_turns_to_the_mean_neighbour_heading_plus_uniform_noise_of_width_eta():
    eta = 0.8
    env, params = make("vicsek", n_agents=50, noise=eta)
    _, state = env.reset(jax.random.key(0), params)
    keys = jax.random.split(jax.random.key(1), 400)
    actions = jax.vmap(lambda k: env.expert_action(k, state, params))(keys)  # [400, 50, 2]
    target = env.mean_neighbour_heading(state, params)
    xi = np.asarray(wrap_angle(actions[..., 1] * params.dt + state.heading - target)).ravel()
    # U[-0.4, 0.4]: bounded by eta / 2 and filling it, mean 0, variance eta^2 / 12 (0.0533)
    assert np.all(np.abs(xi) <= eta / 2 + 1e-5)
    assert xi.min() < -0.39 and xi.max() > 0.39
    assert abs(xi.mean()) < 0.01
    assert abs(xi.var() - eta**2 / 12) < 0.003
    # each decile of [-eta/2, eta/2] holds a tenth of the draws (20,000 draws: 2,000 +- 42 each)
    counts, _ = np.histogram(xi, bins=10, range=(-eta / 2, eta / 2))
    assert np.all(np.abs(counts - xi.size / 10) < 250)
    # fresh noise for every agent and every key: no correlation across agents or across keys
    per = xi.reshape(400, 50)
    assert abs(np.corrcoef(per[:, :-1].ravel(), per[:, 1:].ravel())[0, 1]) < 0.05
    assert abs(np.corrcoef(per[:-1].ravel(), per[1:].ravel())[0, 1]) < 0.05
    assert float(jnp.max(actions[..., 0])) == float(jnp.min(actions[..., 0])) == float(jnp.float32(params.v_max))
