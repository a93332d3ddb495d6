"""Hydra config tree: every option of every group composes, validates and (when cheap) builds."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hydra.utils import instantiate
from hypothesis import given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from gsrl.config import validate
from gsrl.dynamics import LearnedForwardModel, MountainCarOracle
from gsrl.envs import make_env
from gsrl.errors import ConfigError
from gsrl.loggers import NullLogger, WandbLogger
from gsrl.perturbations import Custom, Identity, Linear
from gsrl.policies import MountainCarHeuristic, SB3Policy
from gsrl.settings import AdaptationSettings, settings_from

CONF = Path(__file__).resolve().parents[1] / "conf"

GROUPS = sorted(p.name for p in CONF.iterdir() if p.is_dir())
OPTIONS = [(g, f.stem) for g in GROUPS for f in sorted((CONF / g).glob("*.yaml"))]
# options with mandatory (???) values, and what the test supplies for them
REQUIRED = {
    ("perturbation", "custom"): ["perturbation.fn=custom_perturbations.three_features"],
    ("policy", "sb3"): ["policy.path=PLACEHOLDER"],
    ("policy", "sac"): ["env=pendulum"],  # the zoo's SAC hyperparameters live in conf/env/pendulum.yaml
}


def test_pendulum_brings_its_own_source_policy(compose_cfg):
    """env=pendulum selects policy=sac (continuous torque: no DQN); a policy on the command line wins."""
    assert compose_cfg("env=pendulum").policy.algo == "SAC"
    assert compose_cfg("env=pendulum", "policy=heuristic").policy._target_ == "gsrl.policies.heuristic"
    assert compose_cfg().policy._target_ == "gsrl.source.trained_dqn"


@pytest.fixture(scope="module")
def sb3_zip(tmp_path_factory):
    """A real (untrained) SB3 DQN for MountainCar, saved as a zip: cheap to make and to load."""
    from stable_baselines3 import DQN

    path = tmp_path_factory.mktemp("sb3") / "dqn.zip"
    DQN("MlpPolicy", gym.make("MountainCar-v0"), device="cpu", learning_starts=0).save(path)
    return path


def test_every_group_has_options():
    """The dynamic listing found the shipped groups, so the parametrisation below is not empty."""
    assert {"env", "perturbation", "policy", "forward_model", "adaptation", "logger"} <= set(GROUPS)
    assert len(OPTIONS) >= 12


@pytest.mark.parametrize("group, option", OPTIONS, ids=[f"{g}={o}" for g, o in OPTIONS])
def test_option_composes_and_validates(compose_cfg, sb3_zip, group, option):
    """Each option composes with the defaults, resolves fully and passes validate()."""
    extra = [o.replace("PLACEHOLDER", str(sb3_zip)) for o in REQUIRED.get((group, option), [])]
    cfg = compose_cfg(f"{group}={option}", *extra)
    OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    validate(cfg)


@pytest.mark.parametrize("option", ["custom", "identity", "swap_scale"])
def test_perturbation_options_instantiate(compose_cfg, option):
    """Every perturbation builds and turns an old observation into a float32 new one."""
    cfg = compose_cfg(f"perturbation={option}", *REQUIRED.get(("perturbation", option), []))
    p = instantiate(cfg.perturbation)
    assert isinstance(p, {"custom": Custom, "identity": Identity, "swap_scale": Linear}[option])
    out = p(np.array([-0.5, 0.01], np.float32))
    assert out.dtype == np.float32 and out.ndim == 1
    env = make_env(cfg.env.id, p, cfg.env.full_state_init, cfg.env.max_episode_steps)
    assert env.observation_space.contains(env.reset(seed=0)[0])


def test_swap_scale_is_the_papers_perturbation(compose_cfg):
    """The default perturbation is [position, velocity] -> [2·velocity, position/2]."""
    p = instantiate(compose_cfg().perturbation)
    np.testing.assert_allclose(p(np.array([0.4, -0.02])), [-0.04, 0.2], rtol=1e-6)


def test_heuristic_and_sb3_policies_instantiate(compose_cfg, sb3_zip):
    """Cheap policies build from config and act greedily on a batch of old observations."""
    import torch

    obs = torch.tensor([[-0.5, 0.02], [-0.5, -0.02]])
    heuristic = instantiate(compose_cfg("policy=heuristic").policy)
    assert isinstance(heuristic, MountainCarHeuristic)
    assert heuristic.act(obs).tolist() == [2, 0]
    sb3 = instantiate(compose_cfg("policy=sb3", f"policy.path={sb3_zip}").policy)
    assert isinstance(sb3, SB3Policy) and sb3.n_actions == 3
    actions = sb3.act(obs)
    assert actions.shape == (2,) and actions.dtype == torch.int64


def test_dqn_policy_node_targets_the_cached_trainer(compose_cfg):
    """policy=dqn points at the cached DQN trainer with the cache dir (not instantiated: trains)."""
    cfg = compose_cfg("policy=dqn")
    assert cfg.policy._target_ == "gsrl.source.trained_dqn"
    assert cfg.policy.cache_dir == cfg.cache_dir and cfg.policy.env_id == cfg.env.id


def test_forward_model_options_instantiate(compose_cfg):
    """oracle builds directly; learned trains and caches a model (tiny budget) under cache_dir."""
    from pathlib import Path

    oracle_cfg = compose_cfg("forward_model=oracle")
    assert isinstance(instantiate(oracle_cfg.forward_model)(policy=None), MountainCarOracle)
    cfg = compose_cfg(
        "forward_model=learned",
        "forward_model.transitions=600",
        "forward_model.epochs=1",
        "forward_model.hidden=16",
    )
    model = instantiate(cfg.forward_model)(policy=MountainCarHeuristic(), policy_key={"h": 1})
    assert isinstance(model, LearnedForwardModel)
    assert len(list(Path(cfg.cache_dir).glob("forward_model/*/model.pt"))) == 1


def test_robust_preset_is_the_schemas_defaults(compose_cfg):
    """adaptation=robust (the default) composes to AdaptationSettings() itself: one set of defaults."""
    assert settings_from(compose_cfg("adaptation=robust").adaptation) == AdaptationSettings()
    assert settings_from(compose_cfg().adaptation) == AdaptationSettings()


ENV_CHOSEN = {
    "scale_free_loss": False,
    "scale_free_delta": 0.5,
    "rank_input": True,
    "gradient_steps": 3,
    "circle_outputs": True,
    "reflections": True,
    "max_grad_norm": 0.5,
    "switched_share": 0.5,
    "batch_size": 128,
}


@pytest.mark.parametrize("key", sorted(ENV_CHOSEN))
@pytest.mark.parametrize("env", ["mountain_car", "cartpole", "acrobot", "pendulum"])
def test_the_env_chooses_its_adaptation_keys_and_the_command_line_wins(compose_cfg, env, key):
    """robust's env-chosen keys come from conf/env/<env>.yaml, so env=X alone picks them; an
    override on the command line wins."""
    own = OmegaConf.load(CONF / "env" / f"{env}.yaml")[key]
    assert getattr(settings_from(compose_cfg(f"env={env}").adaptation), key) == own
    override = compose_cfg(f"env={env}", f"adaptation.{key}={ENV_CHOSEN[key]}")
    assert getattr(settings_from(override.adaptation), key) == ENV_CHOSEN[key]


@pytest.mark.parametrize("env", ["mountain_car", "cartpole", "acrobot", "pendulum"])
def test_the_env_chooses_lookahead_and_the_command_line_wins(compose_cfg, env):
    """λ is the env's (Acrobot's f grows errors too fast for 10), so env=X alone picks it; a sweep's
    lookahead=... wins."""
    own = OmegaConf.load(CONF / "env" / f"{env}.yaml").lookahead
    assert compose_cfg(f"env={env}").lookahead == own == (3 if env == "acrobot" else 10)
    assert compose_cfg(f"env={env}", "lookahead=6").lookahead == 6


@pytest.mark.parametrize("env", ["mountain_car", "cartpole", "acrobot", "pendulum"])
def test_acrobot_with_the_oracle_takes_its_own_values_and_the_command_line_wins(compose_cfg, env):
    """conf/env_forward_model/acrobot_oracle.yaml specialises Acrobot with the true dynamics (λ = 1,
    reflections, the clip, one update per env step); the learned f and every other env keep their
    env's values."""
    for forward_model in ("oracle", "learned"):
        cfg = compose_cfg(f"env={env}", f"forward_model={forward_model}")
        s = settings_from(cfg.adaptation)
        special = env == "acrobot" and forward_model == "oracle"
        own = OmegaConf.load(CONF / "env" / f"{env}.yaml")
        assert cfg.lookahead == (1 if special else own.lookahead)
        assert (s.reflections, s.max_grad_norm) == ((True, 1.0) if special else (False, None))
        assert s.gradient_steps == (1 if special else own.gradient_steps)
    override = compose_cfg(
        "env=acrobot", "forward_model=oracle", "lookahead=3", "adaptation.max_grad_norm=null"
    )
    assert override.lookahead == 3 and settings_from(override.adaptation).max_grad_norm is None
    assert not settings_from(
        compose_cfg("env=acrobot", "forward_model=oracle", "adaptation=paper").adaptation
    ).reflections


def test_the_envs_differ_where_measured_and_the_paper_keeps_one_update(compose_cfg):
    """The values the benchmarks chose: CartPole quadratic, MountainCar four updates per env step,
    both with CDF features; the paper preset keeps its one update."""
    cartpole, valley = (
        settings_from(compose_cfg(f"env={e}").adaptation) for e in ("cartpole", "mountain_car")
    )
    assert (cartpole.scale_free_delta, cartpole.rank_input, cartpole.gradient_steps) == (1000.0, True, 1)
    assert (valley.scale_free_delta, valley.rank_input, valley.gradient_steps) == (0.02, True, 4)
    assert settings_from(compose_cfg("env=acrobot").adaptation).circle_outputs
    for other in (valley, cartpole):
        assert not other.circle_outputs and not other.reflections and other.max_grad_norm is None
    assert settings_from(compose_cfg("adaptation=paper").adaptation).gradient_steps == 1


def test_paper_preset_lists_only_what_differs(compose_cfg):
    """Every key of paper.yaml changes a default, and the composed preset differs in those keys only."""
    listed = OmegaConf.to_container(OmegaConf.load(CONF / "adaptation" / "paper.yaml"))
    paper = vars(settings_from(compose_cfg("adaptation=paper").adaptation))
    defaults = vars(AdaptationSettings())
    assert {k for k in defaults if paper[k] != defaults[k]} == set(listed)
    assert paper["targets"] == "stored" and paper["population"] == 1


@pytest.mark.parametrize("option, cls", [("none", NullLogger), ("wandb", WandbLogger)])
def test_logger_options_instantiate(compose_cfg, option, cls):
    """Loggers build without side effects; wandb defaults to offline."""
    logger = instantiate(compose_cfg(f"logger={option}").logger)
    assert type(logger) is cls
    if cls is WandbLogger:
        assert logger.settings["mode"] == "offline" and logger.run is None


def test_missing_required_values_are_reported(compose_cfg):
    """perturbation=custom without perturbation.fn cannot resolve: the key is named."""
    from omegaconf.errors import MissingMandatoryValue

    cfg = compose_cfg("perturbation=custom")
    with pytest.raises(MissingMandatoryValue, match="fn"):
        OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)


def test_cache_dir_defaults_to_env_variable(compose_cfg, monkeypatch, tmp_path):
    """Without an override, cache_dir comes from GSRL_CACHE_DIR (never the user's ~/.cache here)."""
    monkeypatch.setenv("GSRL_CACHE_DIR", str(tmp_path / "from-env"))
    cfg = compose_cfg(cache=False)
    assert cfg.cache_dir == str(tmp_path / "from-env")
    assert cfg.forward_model.cache_dir == cfg.cache_dir


@pytest.mark.parametrize(
    "override, key",
    [
        ("lookahead=0", "lookahead"),
        ("beta=-1", "beta"),
        ("steps=0", "steps"),
        ("eval_every=0", "eval_every"),
        ("threads=0", "threads"),
        ("checkpoint_every=-1", "checkpoint_every"),
        ("eval.episodes=0", "eval.episodes"),
        ("eval.grid=1", "eval.grid"),
        ("adaptation.population=0", "adaptation.population"),
        ("adaptation.lr=0", "adaptation.lr"),
        ("adaptation.epsilon=1.5", "adaptation.epsilon"),
        ("adaptation.switched_share=1.5", "adaptation.switched_share"),
        ("adaptation.pairs_per_window=0", "adaptation.pairs_per_window"),
        ("adaptation.target_update_every=0", "adaptation.target_update_every"),
        ("adaptation.selection_ema=0", "adaptation.selection_ema"),
        ("adaptation.lr_final=-1", "adaptation.lr_final"),
        ("adaptation.scale_free_loss=sometimes", "adaptation.scale_free_loss"),
        ("adaptation.acting_average=1.5", "adaptation.acting_average"),
        ("adaptation.acting_average=often", "adaptation.acting_average"),
    ],
)
def test_validate_rejects_bad_values_naming_the_key(compose_cfg, override, key):
    """validate() raises a one-line ConfigError that starts with the offending key."""
    cfg = compose_cfg("policy=heuristic", "forward_model=oracle", override)
    with pytest.raises(ConfigError) as info:
        validate(cfg)
    message = str(info.value)
    assert message.startswith(f"{key}=") and "\n" not in message


def test_schema_rejects_wrong_types(compose_cfg):
    """The structured schema catches a non-integer lookahead at composition time."""
    with pytest.raises(Exception, match="lookahead"):
        compose_cfg("lookahead=ten")


@pytest.mark.parametrize(
    "override, words",
    [
        ("adaptation.targets=later", ["adaptation.targets", "attached, stored"]),  # an enum: its values
        ("adaptation.population=many", ["adaptation.population"]),
        ("adaptation.tau=0.01", ["adaptation.tau"]),  # a removed knob is an unknown key, not ignored
        ("adaptation.gradient=full", ["adaptation.gradient"]),
    ],
)
def test_adaptation_schema_names_the_key_at_composition(compose_cfg, override, words):
    """The adaptation group is typed: a wrong type, enum value or unknown key fails when composing,
    and the error names the key (and an enum's allowed values)."""
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException) as info:
        compose_cfg(override)
    message = f"{info.value} {info.value.__cause__}"
    assert all(w in message for w in words), message


# --- property tests: random bad values are rejected naming the key, random good ones accepted ---

BAD = {
    "lookahead": st.integers(max_value=0),
    "beta": st.one_of(
        st.floats(max_value=-1e-12, allow_infinity=True, allow_nan=False),
        st.sampled_from([math.nan, math.inf]),
    ),
    "steps": st.integers(max_value=0),
    "eval_every": st.integers(max_value=0),
}
GOOD = {
    "lookahead": st.integers(min_value=1, max_value=10**6),
    "beta": st.floats(min_value=0.0, max_value=1e6, allow_nan=False, allow_infinity=False),
    "steps": st.integers(min_value=1, max_value=10**9),
    "eval_every": st.integers(min_value=1, max_value=10**9),
}


@pytest.mark.parametrize("key", sorted(BAD))
def test_validate_rejects_random_bad_values_naming_the_key(compose_cfg, key):
    """Any out-of-range lookahead / beta / steps / eval_every is a one-line ConfigError naming it."""
    cfg = compose_cfg("policy=heuristic", "forward_model=oracle")

    @settings(max_examples=50, deadline=None)
    @given(value=BAD[key])
    def check(value):
        cfg[key] = value
        with pytest.raises(ConfigError) as info:
            validate(cfg)
        message = str(info.value)
        assert message.startswith(f"{key}=") and "\n" not in message and "must be" in message

    check()


@pytest.mark.parametrize("key", sorted(GOOD))
def test_validate_accepts_random_good_values(compose_cfg, key):
    """Any in-range value of these keys passes validate()."""
    cfg = compose_cfg("policy=heuristic", "forward_model=oracle")

    @settings(max_examples=50, deadline=None)
    @given(value=GOOD[key])
    def check(value):
        cfg[key] = value
        validate(cfg)

    check()


@pytest.mark.parametrize("override", ["lookahead=2.5", "lookahead=abc", "steps=ten", "eval_every=0.5"])
def test_schema_rejects_non_integers_naming_the_key(compose_cfg, override):
    """Non-integer integer keys never reach validate(): the schema names the key at composition."""
    from hydra.errors import ConfigCompositionException
    from omegaconf.errors import ValidationError

    key, value = override.split("=")
    with pytest.raises(ConfigCompositionException) as info:
        compose_cfg(override)
    cause = info.value.__cause__
    assert isinstance(cause, ValidationError) and cause.full_key == key
    assert f"'{value}'" in str(cause) and "Integer" in str(cause)


@pytest.mark.parametrize(
    "key, value",
    [
        ("lookahead", 2.5),
        ("lookahead", "abc"),
        ("lookahead", True),
        ("steps", 1e3),
        ("eval_every", "5"),
        ("beta", "x"),
        ("beta", None),
        ("checkpoint_every", 1.5),
        ("resume", "yes"),
    ],
)
def test_validate_rejects_wrong_types_in_untyped_configs(compose_cfg, key, value):
    """Without the schema (a plain DictConfig from the Python API), validate() still checks types."""
    cfg = OmegaConf.create(OmegaConf.to_container(compose_cfg("policy=heuristic", "forward_model=oracle")))
    cfg[key] = value
    with pytest.raises(ConfigError) as info:
        validate(cfg)
    assert str(info.value).startswith(f"{key}={value!r} is invalid")
