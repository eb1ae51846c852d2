"""`activetouch train | eval | plot` (activetouch/cli.py, cli_run.py): help, one-line errors
naming the bad field before anything compiles, and a tiny train -> resume -> eval -> plot."""

import json
import os
import subprocess
import sys

import pytest

from activetouch import cli

TINY_ARGS = ["--task", "height", "--method", "random", "--seed", "3", "--config", "batch=3",
             "--config", "episode_steps=10", "--config", "eval_every=30", "--config", "eval_episodes=3",
             "--config", "train.steps_per_epoch=4", "--config", "buffer_episodes=12", "--config", "nthread=1",
             "--config", "model.latent_dim=8", "--config", "model.hidden_dim=16", "--config", "model.n_layers=2",
             "--config", "train.batch_size=4", "--config", "train.seq_len=4", "--config", "train.refresh_chunk=12",
             "--config", "plan.num_candidates=8", "--config", "plan.horizon=3", "--no-progress"]


@pytest.mark.fast
@pytest.mark.parametrize("command", [["train"], ["eval"], ["plot"], ["demo"], ["bench"]])
def test_help_of_every_subcommand(command, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(command + ["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and "usage: activetouch" in out
    if command == ["train"]:  # the choices come from the registries
        from envs_mjx.tasks.base import task_names
        assert all(name in " ".join(out.split()) for name in task_names() + ("td3",))


@pytest.mark.parametrize("args, field", [
    (["--task", "cube"], "task"),
    (["--steps", "-5"], "steps"),
    (["--config", "plan.num_candidates=0"], "num_candidates"),
    (["--config", "plan.horizon=0"], "horizon"),
    (["--config", "batch"], "malformed"),
    (["--config", "batch=two"], "batch"),
    (["--config", "model.latent=4"], "model.latent"),
    (["--method", "sac"], "method"),
    (["--backend", "gpu"], "backend"),
    (["--config", "matmul_precision=tf32"], "matmul_precision"),
    (["--config", "plan.rollout.small_solve=qr"], "small_solve"),
    (["--config", "plan.small_solve=unrolled"], "plan.rollout.small_solve"),  # moved: refused with its new place
    (["--config", "plan.candidates=grid"], "candidates"),
    (["--config", "model.property_high=0.5"], "property_low/high"),  # the task's range is not overwritten
])
@pytest.mark.fast
def test_bad_config_fails_with_one_line_naming_the_field(args, field, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["train", "--out", str(tmp_path / "run")] + args)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and field in err and err.startswith("activetouch: error")
    assert not (tmp_path / "run").exists()  # nothing was built


@pytest.mark.fast
def test_bad_bench_argument_fails_with_one_line_naming_it(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["bench", "plan", "--realtime-ms", "50", "--realtime-start", "6"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "--realtime-start" in err


@pytest.mark.fast
def test_bad_config_in_a_fresh_process_exits_2_without_importing_the_filter(tmp_path):
    code = ("import sys; from activetouch import cli\n"
            "try:\n    cli.main(['train', '--out', sys.argv[1], '--config', 'plan.horizon=0'])\n"
            "except SystemExit as e:\n    print('distrax' in sys.modules, 'mujoco.mjx' in sys.modules, e.code)\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "x")], capture_output=True, text=True)
    assert out.stdout.split() == ["False", "False", "2"], out.stderr
    assert "PlanConfig.horizon" in out.stderr


def test_train_resume_eval_plot(tmp_path, capsys):
    out = str(tmp_path / "run")
    with pytest.raises(SystemExit) as e:
        cli.main(["train", "--out", out, "--steps", "30"] + TINY_ARGS)
    assert e.value.code == 0
    with pytest.raises(SystemExit) as e:  # a second run into the same directory is refused
        cli.main(["train", "--out", out, "--steps", "30"] + TINY_ARGS)
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli.main(["train", "--out", out, "--resume", "--steps", "60", "--no-progress"])
    assert e.value.code == 0
    with open(os.path.join(out, "metrics.jsonl")) as f:
        rows = [json.loads(line) for line in f]
    assert [r["env_steps"] for r in rows] == [0, 30, 60]
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        cli.main(["eval", out])
    report = capsys.readouterr().out
    assert e.value.code == 0 and "after 60 env steps: MAE" in report and len(report.strip().splitlines()) == 5
    with pytest.raises(SystemExit) as e:
        cli.main(["plot", out, "--out", str(tmp_path / "fig.png"), "--no-render"])
    assert e.value.code == 0
    assert (tmp_path / "fig.png").exists() and (tmp_path / "fig_episode.png").exists()
    with pytest.raises(SystemExit) as e:
        cli.main(["plot", out, out, "--out", str(tmp_path / "two.png"), "--no-render", "--compare-episodes"])
    assert e.value.code == 0 and (tmp_path / "two_episode.png").exists()
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        cli.main(["plot", out, "--out", str(tmp_path / "bad.png"), "--no-render", "--episode", "99"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "episode 99" in err


@pytest.mark.fast
def test_train_dry_run_prints_the_resolved_config_without_compiling(tmp_path):
    code = ("import json, sys, io, contextlib; from activetouch import cli\n"
            "buf = io.StringIO()\n"
            "with contextlib.redirect_stdout(buf):\n"
            "    try:\n        cli.main(['train', '--dry-run', '--task', 'mass', '--config', 'plan.horizon=8',\n"
            "                  '--config', 'env.property_range=1,3'])\n"
            "    except SystemExit as e:\n        code = e.code\n"
            "c = json.loads(buf.getvalue())\n"
            "print(code, c['task'], c['plan']['horizon'], c['model']['property_low'], c['model']['property_high'],\n"
            "      'distrax' in sys.modules, 'mujoco.mjx' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert out.stdout.split() == ["0", "mass", "8", "1.0", "3.0", "False", "False"], out.stderr
