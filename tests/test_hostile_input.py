"""Input a hostile user gives: one line naming the key or file, exit 2, no traceback, and
nothing left RUNNING in the store."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.conftest import mounted_tmpfs, running_runs


def _refused(result, named: str) -> None:
    assert result.exit_code == 2, result.output
    assert named in result.output, result.output
    assert "Traceback" not in result.output
    assert len(result.output.strip().splitlines()[-1]) < 600  # one line, not an echo


def test_a_preset_that_is_not_text_is_refused(cli, tmp_path: Path) -> None:
    preset = tmp_path / "binary.yaml"
    preset.write_bytes(b"\xff\xfe\x00\x01binary")
    _refused(cli("run", str(preset)), f"{preset}: not UTF-8 text")


@pytest.mark.parametrize("seed", ["4294967296", "99999999999999999999"])
def test_a_seed_past_32_bits_is_refused(cli, client, seed: str) -> None:
    _refused(cli("run", "quickstart", f"seed={seed}"), "seed: Input should be less than")
    assert not running_runs(client)


def test_a_huge_override_value_is_not_echoed_whole(cli) -> None:
    result = cli("run", "quickstart", "collect.steps=" + "x" * 1_000_000)
    _refused(result, "collect.steps")
    assert len(result.output) < 1000


def test_a_pipeline_must_be_bundled_or_an_explicit_yaml_path(cli, tmp_path: Path) -> None:
    evil = tmp_path / "evil.yaml"
    evil.write_text("stages: [collect]\n")
    relative = "../" * 12 + str(evil.with_suffix("")).lstrip("/")
    _refused(cli("run", "quickstart", f"pipeline={relative}"), "pipeline: unknown pipeline")
    _refused(cli("config", "show", "quickstart", f"pipeline={relative}", store=False),
             "pipeline: unknown pipeline")  # fmt: skip


def test_a_meta_json_that_is_not_json_is_refused(cli, tmp_path: Path) -> None:
    folder = tmp_path / "dataset"
    folder.mkdir()
    (folder / "episodes.npz").write_bytes(b"PK")
    (folder / "meta.json").write_text("{not json")
    _refused(cli("fit-model", "quickstart", "--dataset", str(folder)),
             f"{folder / 'meta.json'} is not valid JSON")  # fmt: skip


@pytest.mark.parametrize(
    ("uri", "named"),
    [
        ("foo://bar", "tracking URI foo://bar: unknown scheme 'foo'"),
        ("sqlite:///{tmp}/a-file/runs/mlflow.db", "a-file is a file, not a folder"),
    ],
)
def test_a_tracking_uri_that_cannot_be_a_store_is_refused(cli, tmp_path, uri, named) -> None:
    (tmp_path / "a-file").write_text("")
    result = cli("run", "quickstart", "--tracking-uri", uri.format(tmp=tmp_path), store=False)
    _refused(result, named)


def test_a_corrupted_store_is_refused_with_how_to_start_a_new_one(cli, tmp_path) -> None:
    db = tmp_path / "mlflow.db"
    db.write_bytes(b"SQLite format 3\x00" + bytes(range(256)) * 20)
    result = cli("run", "quickstart", "--tracking-uri", f"sqlite:///{db}", store=False)
    _refused(result, f"tracking store {db} is unreadable")
    assert f"mv {db} {db}.broken" in result.output


def test_a_tracking_server_that_does_not_answer_fails_within_seconds(cli) -> None:
    started = time.perf_counter()
    result = cli("run", "quickstart", "--tracking-uri", "http://127.0.0.1:9", store=False)
    _refused(result, "tracking server http://127.0.0.1:9 does not answer")
    assert time.perf_counter() - started < 20


@pytest.fixture()
def read_only_folder(tmp_path: Path):
    with mounted_tmpfs(tmp_path / "read-only", "ro,size=1m") as folder:
        yield folder


def test_a_store_in_a_read_only_folder_is_refused_naming_it(cli, read_only_folder) -> None:
    db = read_only_folder / "mlflow.db"
    result = cli("run", "quickstart", "--tracking-uri", f"sqlite:///{db}", store=False)
    _refused(result, f"the folder {read_only_folder} is not writable")


def _episodes_file(tmp_path: Path, **changes) -> Path:
    import numpy as np

    from tests.systems import linear_episodes

    arrays = dict(linear_episodes(3, 10).flat())
    arrays.update(changes)
    path = tmp_path / "episodes.npz"
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"episode_lengths": [10, 10, 11]}, "observations has 33 rows"),
        ({"episode_lengths": [10, -10, 30]}, "episode_lengths must be positive integers"),
        ({"episode_lengths": [10.0, 10.0, 10.0]}, "episode_lengths must be positive integers"),
        ({"rewards": ["a"] * 30}, "rewards must be floating point"),
        ({"terminated": [0.5] * 30}, "terminated must be boolean"),
        ({"actions": [0.1] * 30}, "actions must be [steps, action_dim]"),
    ],
)
def test_an_episodes_file_of_the_wrong_layout_is_refused(cli, tmp_path, change, named) -> None:
    import numpy as np

    path = _episodes_file(tmp_path, **{k: np.asarray(v) for k, v in change.items()})
    _refused(cli("fit-model", "quickstart", "--dataset", str(path)), named)


def test_a_dataset_of_another_task_is_refused_naming_both(cli, tmp_path) -> None:
    path = _episodes_file(tmp_path)  # a 2-d state, 1-d action system
    result = cli("fit-model", "quickstart", "--dataset", str(path))
    _refused(result, "observations (2,), actions 1), but env.id=Pendulum-v1 has observations (3,)")


@pytest.fixture(scope="module")
def reacher_model_file(tmp_path_factory) -> Path:
    from mbrl_cli.envs import describe_env
    from mbrl_cli.envs.derive import resolve_task_config
    from mbrl_cli.models.checkpoint import ModelCheckpoint

    cfg = resolve_task_config("quickstart", ["env.id=Reacher-v5", "model.hidden=16"])[0]
    checkpoint = ModelCheckpoint.fresh(cfg.model, describe_env(cfg.env), "cpu")
    return checkpoint.save(tmp_path_factory.mktemp("reacher") / "model")


def test_a_model_of_another_task_is_refused_naming_both(cli, reacher_model_file) -> None:
    result = cli("plan", "quickstart", "plan.use_value=false", "--model", str(reacher_model_file))
    _refused(result, "made for Reacher-v5 (observations (10,), actions 2)")


def test_a_bare_model_file_with_one_byte_changed_is_refused(cli, tmp_path, reacher_model_file):
    data = bytearray(reacher_model_file.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bare = tmp_path / "model.pt"  # no meta.json beside it: no digest to check
    bare.write_bytes(bytes(data))
    result = cli("plan", "quickstart", "env.id=Reacher-v5", "plan.use_value=false",
                 "--model", str(bare))  # fmt: skip
    _refused(result, f"model checkpoint {bare} is damaged")


def test_a_bare_intact_model_file_is_used_and_said_to_carry_no_digest(
    cli, tmp_path, reacher_model_file
) -> None:
    bare = tmp_path / "model.pt"
    bare.write_bytes(reacher_model_file.read_bytes())
    result = cli("plan", "quickstart", "env.id=Reacher-v5", "plan.use_value=false",
                 "plan.samples=16", "plan.elites=2", "plan.iterations=1", "plan.horizon=2",
                 "env.max_episode_steps=5", "--model", str(bare))  # fmt: skip
    assert result.exit_code == 0, result.output
    # the terminal may wrap a long path anywhere, even inside a word
    assert f"--model{bare}carriesnodigest" in "".join(result.stderr.split())
