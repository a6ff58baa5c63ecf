"""TrainConfig's split into a common part, a PPOConfig and, for PS-AIRL only, an AIRLConfig (issue 25
item 3): the stored flat form, the digests that key result cells and caches, and the converter for
files written before the split."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import sys

import pytest

from psairl_jax.config import apply_overrides, default_airl_config, default_expert_config
from psairl_jax.engine.config import AIRL_FIELDS, FLAT_FIELDS, AIRLConfig, HParams, PPOConfig, TrainConfig

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "experiments"))
import common  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
# config_digest of each block as loaded by the pre-split TrainConfig (measured on commit 9ed52a0)
OLD_DIGESTS = {
    ("tracks/fish100/config.json", "ps_airl"): "19427870",
    ("main_rendezvous/results.json", "config", "expert"): "68713efb",
    ("main_vicsek/results.json", "config", "ps_airl"): "b54eb1a1",
}


def _block(path_and_keys) -> dict:
    d = json.loads((RESULTS / path_and_keys[0]).read_text())
    for k in path_and_keys[1:]:
        d = d[k]
    return d


def _stored(cfg: TrainConfig) -> dict:
    return json.loads(json.dumps(cfg.to_dict()))


def _written_back(stored: dict) -> bool:
    """Every key of a stored block (its hparams' too) comes back from from_dict -> to_dict unchanged."""
    back = _stored(TrainConfig.from_dict(stored))
    hp = {k: back["hparams"][k] for k in stored.get("hparams", {})}
    return {k: back[k] for k in stored if k != "hparams"} == {k: v for k, v in stored.items() if k != "hparams"} and (
        hp == stored.get("hparams", {})
    )


def test_a_ps_ppo_and_a_ps_airl_config_round_trip_through_the_flat_and_the_nested_form():
    for cfg in (default_expert_config(20), default_airl_config("vicsek", 5)):
        assert TrainConfig.from_dict(_stored(cfg)) == cfg
        assert TrainConfig.from_dict(dataclasses.asdict(cfg)) == cfg  # nested: {..., "ppo": {}, "airl": {}}
    ppo, airl = default_expert_config(20), default_airl_config("vicsek", 5)
    assert (ppo.algo, ppo.airl, airl.algo) == ("ppo", None, "airl")
    assert airl.airl.policy_warmup == 20 and airl.ppo.anneal_lr is True and ppo.ppo.init_log_std == -1.0


def test_the_flat_form_keeps_every_key_in_its_order_and_a_ps_ppo_config_carries_the_airl_defaults():
    d = default_expert_config(10).to_dict()
    assert list(d) == [*FLAT_FIELDS, "hparams"]
    assert {k: d[k] for k in AIRL_FIELDS} == json.loads(json.dumps(dataclasses.asdict(AIRLConfig())))
    assert d["algo"] == "ppo" and d["hidden"] == [64, 64] and d["env_overrides"] == {"reward_split": "agent"}


@pytest.mark.parametrize("where", sorted(OLD_DIGESTS))
def test_a_committed_flat_config_loads_to_the_same_config_and_digest(where):
    stored = _block(where)
    cfg = TrainConfig.from_dict(stored)
    cfg.validate()
    assert common.config_digest(cfg) == OLD_DIGESTS[where]
    # the stored keys come back with their values; fields added since the file was written take defaults
    back = _stored(cfg)
    assert _written_back(stored)
    assert set(back) - set(stored) <= {"g_state_only", "policy_warmup", "adam_through_freeze", "disc_uniform_frac"}


def test_every_committed_config_block_loads_and_writes_its_values_back():
    blocks = 0
    for path in sorted(RESULTS.rglob("*.json")):
        d = json.loads(path.read_text())
        for key in ("config", None):
            top = d.get(key) if key and isinstance(d, dict) else d
            for name in ("ps_airl", "expert", "ppo"):
                stored = top.get(name) if isinstance(top, dict) else None
                if isinstance(stored, dict) and "hparams" in stored:
                    assert _written_back(stored), (path, name)
                    blocks += 1
    assert blocks >= 30  # 37 blocks in experiments/results when this test was written


def test_the_nested_and_the_flat_builders_give_one_config_and_one_digest():
    cfg = default_airl_config("vicsek", 10)
    nested = dataclasses.replace(
        cfg, ppo=dataclasses.replace(cfg.ppo, hidden=(16,)), airl=dataclasses.replace(cfg.airl, disc_steps=2)
    )
    assert cfg.with_fields(hidden=(16,), disc_steps=2) == nested
    assert common.config_digest(nested) == common.config_digest(TrainConfig.from_dict(_stored(nested)))
    assert common.config_digest(nested) != common.config_digest(cfg)


def test_flat_names_route_to_their_part_and_algo_adds_or_drops_the_airl_part():
    cfg = TrainConfig.from_flat(algo="airl", n_envs=2, n_epochs=3, disc_steps=5, action_likelihood="censored")
    assert (cfg.n_envs, cfg.ppo.n_epochs, cfg.airl.disc_steps, cfg.action_likelihood) == (2, 3, 5, "censored")
    assert cfg.with_fields(algo="ppo").airl is None
    assert TrainConfig.from_flat().with_fields(algo="airl").airl == AIRLConfig()
    assert TrainConfig.from_flat(hidden=[8, 8], env_overrides={"max_steps": 9}).ppo.hidden == (8, 8)
    assert TrainConfig.from_flat(env_overrides={"max_steps": 9}).env_overrides == (("max_steps", 9),)
    over = apply_overrides(default_airl_config("vicsek", 10), {"lr": 1e-3, "bc_warm_start": 500, "hidden": [32]})
    assert (float(over.hparams.lr), over.airl.bc_warm_start, over.ppo.hidden) == (1e-3, 500, (32,))


def test_an_old_flat_ps_ppo_dict_drops_its_unread_airl_values():
    stored = {**_stored(default_expert_config(10)), "disc_steps": 8, "g_hidden": [64, 64]}
    assert TrainConfig.from_dict(stored) == default_expert_config(10)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: TrainConfig.from_flat(n_epoch=3), "unknown training setting(s) n_epoch"),
        (lambda: TrainConfig.from_flat(disc_steps=2), "PS-AIRL setting(s) disc_steps given to a PS-PPO config"),
        (lambda: default_expert_config(10).with_fields(bc_warm_start=5), "PS-AIRL setting(s) bc_warm_start"),
        (lambda: TrainConfig.from_flat(algo="gail"), "unknown algorithm 'gail'; choose one of ppo, airl"),
        (lambda: apply_overrides(default_expert_config(10), {"policy_freeze": 3}), "given to a PS-PPO config"),
        (lambda: apply_overrides(default_airl_config("vicsek", 10), {"algo": "ppo"}), "unknown training setting"),
        (lambda: TrainConfig.from_dict({"ppo": {"disc_steps": 2}}), "the ppo part of a nested training config"),
        (lambda: TrainConfig.from_dict({"airl": {"n_epochs": 2}}), "the airl part of a nested training config"),
        (lambda: TrainConfig.from_dict({"ppo": {}, "algo": "airl"}), "the top level of a nested training config"),
        (lambda: TrainConfig.from_dict({"ppo": [], "airl": None}), "must be an object"),
    ],
)
def test_unknown_and_misplaced_fields_are_refused_in_one_sentence(build, message):
    with pytest.raises(ValueError) as e:
        build()
    assert message in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "cfg, message",
    [
        (TrainConfig(ppo=PPOConfig(n_epochs=0)), "n_epochs must be at least 1, got 0"),
        (TrainConfig(airl=AIRLConfig(disc_batch=0)), "disc_batch must be at least 1, got 0"),
        (TrainConfig(airl=AIRLConfig(h_hidden=(0,))), "layer widths must be positive"),
        (TrainConfig(airl=AIRLConfig(bc_lr=2.0)), "bc_lr must be between 0 and 1, got 2.0"),
        (TrainConfig(ppo=PPOConfig(hidden=(8, 0))), "layer widths must be positive"),
        (TrainConfig(ppo={"n_epochs": 4}), "the ppo part must be a PPOConfig, got dict"),
        (TrainConfig(airl=PPOConfig()), "the airl part must be an AIRLConfig or None, got PPOConfig"),
        (TrainConfig(hparams=HParams(gamma=2.0)), "gamma must be <= 1"),
    ],
)
def test_validate_checks_each_part(cfg, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        cfg.validate()


def test_a_ps_ppo_config_skips_the_airl_checks_it_has_no_fields_for():
    TrainConfig(n_envs=2, n_steps=8, n_agents=2).validate()
    assert TrainConfig().algo == "ppo" and TrainConfig(airl=AIRLConfig()).algo == "airl"
