"""method=retrain: a new DQN trained on the perturbed env, evaluated and logged like a GSRL run."""

from __future__ import annotations

import json

import pytest
from test_launch import FAST as LAUNCH_FAST
from test_launch import SUMMARY_KEYS
from test_pipeline import FAST, read_metrics, run_numbers

from gsrl.errors import ConfigError
from gsrl.pipeline import build_logger, run

RETRAIN = [*FAST, "method=retrain", "method.hyperparams.learning_starts=100"]
GSRL_ONLY = (
    "translator/",
    "loss/",
    "population/",
    "forward_model/",
    "adaptation/",
    "identifiability/",
    "label_free/",
)


def shared(keys) -> set[str]:
    return {k for k in keys if not k.startswith(GSRL_ONLY)}


def test_retrain_writes_the_same_metrics_and_summary_as_gsrl(compose_cfg, tmp_path):
    """Same metric names against env steps, same summary keys, minus what only a translator has."""
    summary = run(compose_cfg(*RETRAIN, "steps=600", "eval_every=200"), output_dir=tmp_path / "retrain")
    gsrl = run(
        compose_cfg(*FAST, "steps=200", "eval_every=100", "adaptation.learning_starts=50"),
        output_dir=tmp_path / "gsrl",
    )
    rows = read_metrics(tmp_path / "retrain" / "metrics.csv")
    gsrl_columns = list(read_metrics(tmp_path / "gsrl" / "metrics.csv")[0])
    assert list(rows[0]) == [c for c in gsrl_columns if c in shared(gsrl_columns)]
    assert {
        "env_steps",
        "episodes",
        "eval/return",
        "eval/return_std",
        "eval/agreement",
        "eval/recovered",
    } <= set(rows[0])
    # exactly `steps` env steps although 600 is no multiple of the DQN's train_freq (16)
    assert [int(r["env_steps"]) for r in rows] == [0, 200, 400, 600]
    assert summary["env_steps"] == 600 and summary["status"] == "finished"
    assert all(0.0 <= float(r["eval/agreement"]) <= 1.0 for r in rows)
    assert int(rows[-1]["episodes"]) == summary["episodes"] >= 3  # 200-step episodes at the most
    assert summary["final_gt_error"] is None and summary["config"]["method"]["name"] == "retrain"
    assert summary["source_return"] == gsrl["source_return"]  # the same reference, the same criterion
    assert summary["final_agreement"] == pytest.approx(float(rows[-1]["eval/agreement"]))
    on_disk = json.loads((tmp_path / "retrain" / "summary.json").read_text())
    assert set(on_disk) == shared(gsrl) and set(on_disk) >= {"auc_return", "objective", "wall_s"}
    names = {p.name for p in (tmp_path / "retrain").iterdir()}
    assert {"metrics.csv", "summary.json", "dqn.zip", "policy_maps.png"} <= names
    assert "translator.pt" not in names


def test_retrain_is_reproducible(compose_cfg, tmp_path):
    """The seed seeds the DQN: the same seed gives the same evaluations and summary, another seed others."""
    cfg = compose_cfg(*RETRAIN, "steps=300", "eval_every=150")
    a = run(cfg, output_dir=tmp_path / "a")
    b = run(cfg, output_dir=tmp_path / "b")
    run(compose_cfg(*RETRAIN, "steps=300", "eval_every=150", "seed=1"), output_dir=tmp_path / "c")
    assert run_numbers(a) == run_numbers(b)

    def rows(out):
        return [
            {k: v for k, v in r.items() if k != "time/adaptation_s"}
            for r in read_metrics(tmp_path / out / "metrics.csv")
        ]

    assert rows("a") == rows("b") and len(rows("a")) == 3
    assert rows("c") != rows("a")


def test_a_runner_that_cannot_be_imported_is_one_config_error(compose_cfg, tmp_path):
    """A method whose _target_ names no runner class stops the run before any output is written."""
    with pytest.raises(ConfigError, match=r"method\._target_='gsrl\.finetune\.Finetune' is not importable"):
        run(compose_cfg(*FAST, "method._target_=gsrl.finetune.Finetune"), output_dir=tmp_path / "never")
    assert not (tmp_path / "never").exists()


def test_retraining_takes_the_envs_own_dqn_hyperparameters(compose_cfg):
    """method=retrain's DQN is the env's zoo DQN (conf/env/*.yaml), so CartPole retrains with CartPole's
    values; one key can still be overridden alone, without touching the source policy's."""
    from omegaconf import OmegaConf

    for env in ("mountain_car", "cartpole", "acrobot"):
        cfg = compose_cfg(f"env={env}", "method=retrain")
        assert OmegaConf.to_container(cfg.method.hyperparams, resolve=True) == OmegaConf.to_container(
            cfg.env.dqn.hyperparams, resolve=True
        )
    cfg = compose_cfg("env=cartpole", "method=retrain", "method.hyperparams.learning_starts=100")
    assert cfg.method.hyperparams.learning_starts == 100 and cfg.policy.hyperparams.learning_starts == 1000


def test_bad_dqn_hyperparameter_is_a_config_error(compose_cfg, tmp_path):
    """A misspelt DQN hyperparameter names method.hyperparams instead of raising a TypeError."""
    with pytest.raises(ConfigError, match=r"method\.hyperparams="):
        run(compose_cfg(*RETRAIN, "+method.hyperparams.learning_rat=0.1"), output_dir=tmp_path / "out")


@pytest.mark.parametrize("method", ["gsrl", "retrain"])
def test_wandb_job_type_is_the_method(compose_cfg, method):
    """W&B runs of the two methods are told apart by job_type; an explicit other value wins."""
    cfg = compose_cfg("logger=wandb", f"method={method}")
    assert build_logger(cfg).settings["job_type"] == method
    custom = compose_cfg("logger=wandb", f"method={method}", "logger.job_type=sweep7")
    assert build_logger(custom).settings["job_type"] == "sweep7"


@pytest.mark.slow
def test_launch_retrain(launch, tmp_path):
    """`python launch.py method=retrain` finishes with the usual outputs and an offline W&B run."""
    out = tmp_path / "run"
    args = ["method=retrain", "method.hyperparams.learning_starts=50", "steps=200", "eval_every=100"]
    proc = launch(*LAUNCH_FAST, *args, f"cache_dir={tmp_path / 'cache'}", f"hydra.run.dir={out}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) >= SUMMARY_KEYS and summary["status"] == "finished"
    assert [int(r["env_steps"]) for r in read_metrics(out / "metrics.csv")] == [0, 100, 200]
    assert len(list((out / "wandb").glob("offline-run-*"))) == 1 and (out / "dqn.zip").is_file()
    assert "[gsrl] finished" in proc.stdout


def test_retrain_rejects_continuous_actions(compose_cfg, tmp_path):
    """The baseline is a DQN: Pendulum's torques are a one-line error naming the method."""
    with pytest.raises(ConfigError, match=r"method=retrain is invalid for env.id='Pendulum-v1'"):
        run(
            compose_cfg(*FAST, "env=pendulum", "perturbation=permute", "method=retrain"),
            output_dir=tmp_path / "x",
        )


def test_training_leaves_no_sb3_log_dirs_in_the_temp_dir(compose_cfg, tmp_path, monkeypatch):
    """SB3's default logger makes an empty tempdir/SB3-<time> per learn(); ours writes nowhere."""
    import tempfile

    from gsrl.perturbations import Identity
    from gsrl.retrain import Retrain
    from gsrl.specs import env_spec

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    cfg = compose_cfg(*FAST, "method=retrain")
    hyperparams = {"learning_starts": 10, "buffer_size": 100, "batch_size": 8}
    Retrain(cfg, env_spec(cfg.env.id), None, Identity(), hyperparams).train(20, lambda: None)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith("SB3-")] == []
