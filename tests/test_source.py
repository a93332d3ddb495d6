"""Source policies the framework trains: checked against a competent return before they are cached."""

from __future__ import annotations

import json

import pytest
from omegaconf import OmegaConf

from gsrl.cache import entry_dir
from gsrl.errors import ConfigError
from gsrl.source import CHECK_FILE, trained_sb3

TINY = {"learning_starts": 50, "buffer_size": 500, "batch_size": 16, "train_freq": 4, "gradient_steps": 1}


def train(cache, **kwargs):
    """A DQN on CartPole for 300 env steps: far from balancing (its return is ~10-60, not 475)."""
    return trained_sb3("CartPole-v1", 0, 300, TINY, str(cache), algo="DQN", **kwargs)


def test_a_policy_below_the_competent_return_is_retrained_then_refused_and_never_cached(tmp_path):
    """Every seed tried is named with its return in one line, and the cache holds no policy; the retry's
    seed is one no other policy.seed starts from (policy.seed=1 must not silently reuse it)."""
    with pytest.raises(ConfigError) as info:
        train(tmp_path, min_return=475.0, attempts=2)
    message = str(info.value)
    assert message.startswith("policy.min_return=475.0 is not reached by DQN on CartPole-v1 (seed 0: ")
    assert "seed 1000000: " in message and "\n" not in message and "policy.timesteps" in message
    assert not list((tmp_path / "policy").glob("*/model.zip"))


def test_a_competent_policy_is_cached_with_its_check(tmp_path):
    """The cached policy's check says which seed trained it and the return it reached."""
    train(tmp_path, min_return=0.0)
    (record,) = [json.loads(p.read_text()) for p in (tmp_path / "policy").glob(f"*/{CHECK_FILE}")]
    assert record["seed"] == 0 and record["return"] >= 0.0 and record["min_return"] == 0.0
    train(tmp_path, min_return=0.0)  # from the cache: no new entry
    assert len(list((tmp_path / "policy").glob("*/model.zip"))) == 1


def test_a_cached_policy_is_checked_against_a_stricter_min_return_before_use(tmp_path):
    """An entry cached under a lower bar (or before checks existed) is checked again when used."""
    train(tmp_path, min_return=None)  # no bar: cached, its return recorded all the same
    with pytest.raises(ConfigError, match=r"policy\.min_return=475\.0 is not reached"):
        train(tmp_path, min_return=475.0)
    for record in (tmp_path / "policy").glob(f"*/{CHECK_FILE}"):
        record.unlink()  # an entry cached before checks existed: evaluated now
    with pytest.raises(ConfigError, match=r"policy\.min_return=475\.0 is not reached"):
        train(tmp_path, min_return=475.0)


def test_the_key_of_a_policy_does_not_depend_on_the_order_of_its_hyperparams(tmp_path):
    """A config reloaded with its keys in another order (summary.json sorts them) finds the same policy."""
    trained_sb3("CartPole-v1", 0, 300, OmegaConf.create(TINY), str(tmp_path))
    trained_sb3("CartPole-v1", 0, 300, OmegaConf.create(dict(reversed(TINY.items()))), str(tmp_path))
    assert len(list((tmp_path / "policy").glob("*/model.zip"))) == 1


def test_a_policy_cached_under_the_old_retry_rule_is_kept_only_if_its_own_seed_trained_it(tmp_path):
    """Before 2026-12-24 a retry of seed s trained s + 1 (another policy.seed's policy): such an entry
    is retrained, while one its own seed trained is adopted as it is."""
    train(tmp_path, min_return=None)
    (entry,) = (tmp_path / "policy").glob("*/model.zip")
    key = json.loads((entry.parent / "key.json").read_text())
    del key["retry_stride"]  # the key's form before the new rule
    old = entry.parent.rename(entry_dir(tmp_path, "policy", key))
    train(tmp_path, min_return=None)
    assert entry.parent.is_symlink() and entry.resolve() == (old / "model.zip").resolve()  # adopted
    entry.parent.unlink()
    record = json.loads((old / CHECK_FILE).read_text())
    (old / CHECK_FILE).write_text(json.dumps({**record, "seed": 1}))  # a retry trained it
    train(tmp_path, min_return=None)
    assert entry.is_file() and not entry.parent.is_symlink()  # trained anew under the new key
