"""`mbrl doctor`: the checks a new user needs before a first run, each with its fix."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

RENDER_PROBE = """
import gymnasium as gym, numpy as np
env = gym.make("InvertedPendulum-v5", render_mode="rgb_array", width=64, height=64)
env.reset(seed=0)
frame = env.render()
assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8, frame.shape
assert frame.std() > 0, "blank frame"
env.close()
"""


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""
    warning: bool = False  # worth knowing, but nothing to repair: does not fail doctor


def check_torch() -> Check:
    try:
        import torch
    except Exception as exc:  # an install problem is what this reports
        return Check("torch", False, f"import failed: {exc}", "pip install torch (see README)")
    cuda = torch.cuda.is_available()
    device = torch.cuda.get_device_name(0) if cuda else "cpu only"
    x = torch.randn(256, 256)
    started = time.perf_counter()
    for _ in range(10):
        x @ x
    gflops = 10 * 2 * 256**3 / (time.perf_counter() - started) / 1e9
    detail = (
        f"{torch.__version__}, {device}, {torch.get_num_threads()} threads, {gflops:.0f} GFLOP/s"
    )
    return Check("torch", True, detail)


def check_render() -> Check:
    """A 64x64 frame from MuJoCo, tried per GL backend in a fresh process."""
    from mbrl_cli.envs.gl import BACKENDS, INSTALL_HINT

    tried = []
    user = os.environ.get("MUJOCO_GL")
    for backend in (user,) if user else BACKENDS:
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        try:
            done = subprocess.run([sys.executable, "-c", RENDER_PROBE], env=env,
                                  capture_output=True, text=True, timeout=60)  # fmt: skip
        except subprocess.TimeoutExpired:
            tried.append(f"{backend}: timed out")
            continue
        if done.returncode == 0:
            return Check("mujoco render 64x64", True, f"MUJOCO_GL={backend} works")
        last = (done.stderr.strip().splitlines() or ["failed"])[-1]
        tried.append(f"{backend}: {last[:120]}")
    return Check("mujoco render 64x64", False, "; ".join(tried), INSTALL_HINT)


def check_robotics() -> Check:
    try:
        import gymnasium as gym

        from mbrl_cli.envs.factory import import_robotics

        gymnasium_robotics = import_robotics()
        gym.register_envs(gymnasium_robotics)
        env = gym.make("FetchReach-v4")
        env.reset(seed=0)
        env.close()
    except Exception as exc:
        return Check("gymnasium-robotics", False, f"{type(exc).__name__}: {exc}"[:200],
                     "pip install gymnasium-robotics (pip install -e . installs it)")  # fmt: skip
    return Check("gymnasium-robotics", True, f"{gymnasium_robotics.__version__}, FetchReach-v4")


def check_store(tracking_uri: str | None) -> Check:
    """MLflow's round trip (a run with a metric, read back) on a temporary store, so that
    doctor leaves nothing in the user's; the user's store is only checked for access."""
    import tempfile

    from mbrl_cli.tracking import TrackingStore
    from mbrl_cli.tracking.store import default_tracking_uri

    where = tracking_uri or default_tracking_uri()
    fix = "make runs/ writable, or pass --tracking-uri / MLFLOW_TRACKING_URI"
    with tempfile.TemporaryDirectory(prefix="mbrl-doctor-") as folder:
        store = None
        try:
            store = TrackingStore(f"sqlite:///{folder}/mlflow.db")
            run = store.start_run(store.experiment_id("doctor"), "doctor")
            run.log_metrics({"doctor/ok": 1.0}, 0)
            run.finish()
            assert store.get_run(run.run_id).metrics["doctor/ok"] == 1.0
        except Exception as exc:
            return Check("tracking store", False, f"MLflow: {type(exc).__name__}: {exc}"[:200],
                         "pip install -e . (reinstalls mlflow)")  # fmt: skip
        finally:
            if store is not None:
                store.close()
    if where.startswith("sqlite:///"):
        db = Path(where.removeprefix("sqlite:///"))
        folder = db.parent if db.parent.exists() else db.parent.parent
        if not os.access(folder, os.W_OK) or (db.exists() and not os.access(db, os.W_OK)):
            return Check("tracking store", False, f"{where}: not writable", fix)
        return Check("tracking store", True, f"MLflow works; {where} writable")
    try:
        store = TrackingStore(where)  # a server: reachable and answering
        store.recent_runs(limit=1)
        store.close()
    except Exception as exc:
        return Check("tracking store", False, f"{where}: {type(exc).__name__}: {exc}"[:200], fix)
    return Check("tracking store", True, f"MLflow works; {where} answers")


def _tiny_fit(seed: int) -> list[float]:
    """Seeded Pendulum data and a few model updates: the losses, bit for bit."""
    import numpy as np

    from mbrl_cli.config.schema import EnvConfig, ModelConfig
    from mbrl_cli.envs import describe_env, make_env
    from mbrl_cli.models.checkpoint import ModelCheckpoint
    from mbrl_cli.pipeline.engine import seed_everything
    from mbrl_cli.policies import RandomPolicy
    from mbrl_cli.policies.rollout import collect_steps

    seed_everything(seed)
    rng = np.random.default_rng(seed)
    cfg = EnvConfig()
    env = make_env(cfg)
    spec = describe_env(cfg)
    episodes, _ = collect_steps(env, RandomPolicy(spec.action_dim, rng), 200, rng)
    env.close()
    model_cfg = ModelConfig.model_validate({"hidden": 32, "layers": 2, "mlp": {"max_epochs": 2}})
    checkpoint = ModelCheckpoint.fresh(model_cfg, spec, "cpu")
    losses: list[float] = []
    checkpoint.trainer.fit(episodes, rng, lambda values, step: losses.extend(values.values()))
    return losses


def check_determinism() -> Check:
    first, second = _tiny_fit(0), _tiny_fit(0)
    if first and first == second:
        return Check("determinism", True, f"two seeded runs: {len(first)} losses bitwise equal")
    fix = "set OMP_NUM_THREADS to a fixed value; use device=cpu for exact repeats"
    return Check("determinism", False, "two seeded runs gave different losses", fix)


def check_cores() -> Check:
    """Whether other mbrl runs share this machine's cores (then each gets fewer threads,
    and timings are not this machine's)."""
    from mbrl_cli.threads import other_mbrl_runs, plan_threads

    plan = plan_threads()
    others = other_mbrl_runs()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    detail = (
        f"{plan.cores} cores, a run started now gets {plan.threads} of them ({plan.source}); "
        f"load {load:.1f}"
    )
    if not others:
        return Check("cores", True, detail)
    pids = ", ".join(str(p) for p in others[:5])
    runs = "1 other mbrl run" if len(others) == 1 else f"{len(others)} other mbrl runs"
    return Check(
        "cores",
        True,
        f"oversubscribed: {runs} (pid {pids}) share the cores; {detail}",
        "let them finish before timing anything; runs started now share the cores",
        warning=True,
    )


def run_checks(tracking_uri: str | None) -> list[Check]:
    checks: list[Callable[[], Check]] = [
        check_torch,
        check_render,
        check_robotics,
        lambda: check_store(tracking_uri),
        check_determinism,
        check_cores,
    ]
    results = []
    for check in checks:
        try:
            results.append(check())
        except Exception as exc:  # a check that breaks is itself a finding
            name = getattr(check, "__name__", "check").removeprefix("check_")
            results.append(Check(name, False, f"{type(exc).__name__}: {exc}"[:200], "see above"))
    return results
