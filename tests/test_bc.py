import jax
import jax.numpy as jnp
import numpy as np
import pytest

from psairl_jax.bc import bc_loss, train_bc
from psairl_jax.networks import PolicyNet

W = jnp.array([[1.0, -0.5, 0.3], [0.2, 0.8, -1.0]])
BIAS = jnp.array([0.5, -0.3])
NOISE_STD = 0.1


def test_bc_loss_is_the_negative_mean_gaussian_log_likelihood():
    apply = lambda p, o: (jnp.zeros((o.shape[0], 1)), jnp.zeros((o.shape[0], 1)))
    actions = jnp.array([[0.0], [2.0]])
    # -mean(log N(a; 0, 1)) = 0.5 log(2 pi) + 0.5 * mean(a^2) = 0.5 log(2 pi) + 1.
    np.testing.assert_allclose(bc_loss({}, apply, jnp.zeros((2, 3)), actions), 0.5 * np.log(2 * np.pi) + 1.0, rtol=1e-6)


def test_bc_recovers_a_linear_gaussian_expert():
    k = jax.random.split(jax.random.key(0), 4)
    obs = jax.random.normal(k[0], (2000, 3))
    actions = obs @ W.T + BIAS + NOISE_STD * jax.random.normal(k[1], (2000, 2))
    params, info = train_bc(k[2], obs, actions, hidden=(32, 32), lr=3e-3, batch_size=64, max_epochs=60)

    fresh = jax.random.normal(k[3], (500, 3))
    target = fresh @ W.T + BIAS
    mean, log_std = PolicyNet(hidden=(32, 32), action_dim=2).apply(params, fresh)
    rmse = float(jnp.sqrt(jnp.mean(jnp.square(mean - target))))
    assert rmse < 0.1 * float(jnp.std(target))  # action scale ~1.3
    std = np.exp(np.asarray(log_std[0]))
    assert np.all((std > NOISE_STD / 1.5) & (std < NOISE_STD * 1.5))
    assert info["best_val_loss"] == min(info["val_losses"])
    assert info["train_losses"][-1] < info["train_losses"][0] - 2.0


def test_bc_stops_early_on_a_tiny_noisy_problem_and_keeps_the_best_epoch():
    k = jax.random.split(jax.random.key(1), 3)
    obs = jax.random.normal(k[0], (40, 2))
    actions = 0.6 * jax.random.normal(k[1], (40, 1))  # pure noise: nothing to learn but its scale
    _, info = train_bc(
        k[2],
        obs,
        actions,
        hidden=(64, 64),
        lr=1e-2,
        batch_size=16,
        max_epochs=500,
        patience=5,
        val_fraction=0.25,
    )
    assert info["epochs_run"] < 500
    best_epoch = int(np.argmin(info["val_losses"]))
    assert info["epochs_run"] == best_epoch + 1 + 5
    assert info["best_val_loss"] == info["val_losses"][best_epoch]
    assert len(info["train_losses"]) == len(info["val_losses"]) == info["epochs_run"]


@pytest.mark.parametrize(
    "obs_shape, act_shape, kwargs",
    [
        ((10, 3), (9, 2), {}),
        ((1, 3), (1, 2), {}),
        ((10,), (10, 2), {}),
        ((10, 3), (10, 2), {"val_fraction": 1.0}),
    ],
)
def test_train_bc_rejects_bad_inputs_with_a_clear_value_error(obs_shape, act_shape, kwargs):
    with pytest.raises(ValueError, match=r"\.$"):
        train_bc(jax.random.key(0), jnp.zeros(obs_shape), jnp.zeros(act_shape), **kwargs)


def test_the_validation_split_holds_whole_episodes_never_seen_in_training():
    from psairl_jax.bc import episode_split

    episode_ids = np.repeat(np.arange(10), 30)  # 10 episodes of 30 transitions
    val, train = episode_split(jax.random.key(0), episode_ids, 0.2)
    assert set(episode_ids[val]).isdisjoint(set(episode_ids[train]))
    assert len(set(episode_ids[val])) == 2 and len(val) == 60 and len(train) == 240
    assert sorted(np.concatenate([val, train]).tolist()) == list(range(300))


def test_train_bc_with_episode_ids_validates_on_held_out_episodes():
    # two episodes of a deterministic expert a = o / 2: the held-out episode's loss falls only if the
    # map generalises from the other episode (one episode in each split, nothing shared)
    key = jax.random.key(3)
    obs = np.asarray(jax.random.normal(key, (400, 1)))
    acts = np.concatenate([0.5 * obs, 0.5 * obs], axis=1)
    ids = np.repeat(np.arange(2), 200)
    _, info = train_bc(
        jax.random.key(1), obs, acts, hidden=(8,), batch_size=16, max_epochs=30, patience=30, episode_ids=ids
    )
    assert info["epochs_run"] == 30 and info["val_losses"][-1] < info["val_losses"][0] - 1.0
    with pytest.raises(ValueError, match="at least 2 episodes"):
        train_bc(jax.random.key(1), obs, acts, hidden=(8,), max_epochs=2, episode_ids=np.zeros(400, int))


def _linear_problem(m=1000):
    k = jax.random.split(jax.random.key(5), 2)
    obs = jax.random.normal(k[0], (m, 2))
    return obs, 0.5 * obs[:, :1] + 0.1 * jax.random.normal(k[1], (m, 1))


def test_a_sample_budget_and_checks_every_few_minibatches_bound_the_work_as_computed():
    obs, actions = _linear_problem()  # 900 training rows: 9 minibatches of 100 per epoch
    settings = dict(hidden=(8,), batch_size=100, max_epochs=50, patience=50, val_fraction=0.1)
    # a round = the 3 minibatches of 250 samples rounded up; 1000 samples need 4 rounds of 300
    _, info = train_bc(jax.random.key(0), obs, actions, max_samples=1000, check_every=250, **settings)
    assert (info["epochs_run"], info["samples_seen"]) == (4, 1200)
    assert len(info["val_losses"]) == 4
    # no check_every: whole epochs, 2 of them for 1000 samples (the second one finishes the budget)
    _, info = train_bc(jax.random.key(0), obs, actions, max_samples=1000, **settings)
    assert (info["epochs_run"], info["samples_seen"]) == (2, 1800)
    # the epochs cap still holds under a larger budget
    _, info = train_bc(jax.random.key(0), obs, actions, max_samples=10**9, **{**settings, "max_epochs": 3})
    assert (info["epochs_run"], info["samples_seen"]) == (3, 2700)


def test_a_flat_loss_stops_training_but_the_best_check_is_kept():
    obs, actions = _linear_problem()
    settings = dict(hidden=(8,), batch_size=100, max_epochs=40, patience=3, val_fraction=0.1, lr=3e-3)
    _, free = train_bc(jax.random.key(0), obs, actions, **settings)
    assert free["epochs_run"] == 40  # the loss still falls a little every epoch
    # a gain of at least 10 nats per sample never comes again after the first check: 1 + patience checks
    _, flat = train_bc(jax.random.key(0), obs, actions, min_delta=10.0, **settings)
    assert flat["epochs_run"] == 1 + 3
    assert flat["val_losses"] == free["val_losses"][:4]  # the same steps until it stopped
    assert flat["best_val_loss"] == min(flat["val_losses"]) < flat["val_losses"][0]


@pytest.mark.parametrize("kwargs", [{"max_samples": 0}, {"check_every": 0}, {"min_delta": -1.0}])
def test_bad_budget_settings_are_refused_in_one_sentence(kwargs):
    obs, actions = _linear_problem(100)
    with pytest.raises(ValueError, match=r"must be >= .*\.$"):
        train_bc(jax.random.key(0), obs, actions, **kwargs)
