"""The user's own task: entry points, gymnasium's import form, env.kwargs, dm_control, and
exit 2 naming env.id when the task does not import or construct."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mbrl_cli.config.schema import EnvConfig
from mbrl_cli.envs import make_env
from mbrl_cli.envs.factory import describe_env
from tests.conftest import TINY, running_runs

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "point_mass.py"


def test_entry_point_and_import_form_build_the_same_task_with_its_kwargs() -> None:
    by_entry = EnvConfig(id="examples.point_mass:PointMassEnv", max_episode_steps=100)
    by_import = EnvConfig(id="examples.point_mass:PointMass-v0")
    assert replace(describe_env(by_entry), env_id="") == replace(describe_env(by_import), env_id="")
    assert describe_env(by_import).max_episode_steps == 100  # the registered limit
    assert describe_env(by_import).obs_shape == (6,)
    # env.kwargs reach the constructor: without friction the mass keeps its speed
    ends = {}
    for friction in (0.0, 5.0):
        cfg = EnvConfig(id="examples.point_mass:PointMass-v0", kwargs={"friction": friction})
        with make_env(cfg) as env:
            env.reset(seed=0)
            env.step(np.ones(2))
            obs, *_ = env.step(np.zeros(2))
            ends[friction] = float(np.abs(obs[2:4]).sum())
    assert ends[0.0] > 1.5 * ends[5.0] > 0


def test_a_task_of_ones_own_runs_a_pipeline_from_its_project_folder(tmp_path) -> None:
    """As a user would: their module beside them, the installed `mbrl` command, a real store."""
    project = tmp_path / "project"
    project.mkdir()
    shutil.copy(EXAMPLE, project / "my_envs.py")
    mbrl = Path(sys.executable).with_name("mbrl")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run(
        [str(mbrl), "run", "quickstart", "env.id=my_envs:PointMassEnv",
         "env.max_episode_steps=100", "env.kwargs.friction=0.5", *TINY,
         "--json", "--tracking-uri", uri],
        cwd=project, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)
    from mlflow.tracking import MlflowClient

    run = MlflowClient(tracking_uri=uri).get_run(summary["run_id"])
    assert run.info.status == "FINISHED"
    assert run.data.params["env.id"] == "my_envs:PointMassEnv"
    assert run.data.params["env.kwargs.friction"] == "0.5"
    # a return of 100 steps at distances of at most 2*sqrt(8): a real measurement
    assert -600 < run.data.metrics["final/eval_return_mean"] < 0


def test_dm_control_tasks_through_shimmy_state_and_pixels() -> None:
    pytest.importorskip("shimmy")
    state = describe_env(EnvConfig(id="dm_control/cartpole-swingup-v0"))
    assert state.obs_shape == (5,) and state.action_dim == 1
    assert state.max_episode_steps == 1000  # dm_control's own limit
    pixels = EnvConfig(id="dm_control/cartpole-swingup-v0", obs="pixels")
    with make_env(pixels) as env:
        frame, info = env.reset(seed=0)
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
        assert frame.std() > 5 and info["state"].shape == (5,)


BROKEN_MODULE = "raise RuntimeError('the arm controller is not connected')\n"


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["env.id=no_such_package.envs:ArmEnv"], "ModuleNotFoundError"),
        (["env.id=examples.point_mass:NoSuchEnv"], "NoSuchEnv"),
        (["env.id=examples.point_mass:PointMassEnv", "env.kwargs.bogus=1"], "bogus"),
        (["env.id=broken_envs_for_test:ArmEnv"], "the arm controller is not connected"),
        (["env.id=examples.point_mass:DT"], "class or function 'DT'"),
    ],
)
def test_a_task_that_does_not_import_or_construct_exits_2_naming_env_id(
    cli, client, tmp_path, monkeypatch, overrides, named
) -> None:
    (tmp_path / "broken_envs_for_test.py").write_text(BROKEN_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    result = cli("run", "quickstart", *overrides)
    assert result.exit_code == 2, result.output
    assert "env.id=" in result.stderr and named in result.stderr
    assert "Traceback" not in result.output
    assert running_runs(client) == []
