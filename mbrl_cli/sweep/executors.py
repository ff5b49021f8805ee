"""Where sweep trials run. Every executor runs the same thing: one `mbrl run` process per
trial (`run_trial_process`), so a trial behaves exactly like a run started by hand.

An executor takes the trials and a callback for each finished one, which may hand back
a trial to run again (a retry of one whose process or node died); `stop()` (after Ctrl-C)
interrupts what is running, which marks those runs KILLED. Adding one (Slurm, say) means a
class here and an entry in `EXECUTORS`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from mbrl_cli.errors import UserError
from mbrl_cli.sweep.grid import Cell

STOP_GRACE_S = 60.0
POLL_S = 0.2


@dataclass(frozen=True)
class Trial:
    index: int
    cell: Cell
    args: tuple[str, ...]  # after `python -m mbrl_cli`
    threads: int = 1


@dataclass
class TrialOutcome:
    trial: Trial
    returncode: int
    stdout: str = ""
    stderr_tail: str = ""
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def lost(self) -> bool:
        """The trial's process or node died under it (a signal, a lost Ray worker), as
        opposed to mbrl ending it: worth another try from its last checkpoint."""
        return self.returncode < 0 or bool(self.extra.get("lost"))


OnDone = Callable[[TrialOutcome], "Trial | None"]  # may return a trial to run again


PARENT_ENV = "MBRL_TRIAL_PARENT"  # the pid a trial's process must not outlive


def trial_env(threads: int) -> dict[str, str]:
    """Each trial gets its share of the cores: torch reads these at start."""
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    env[PARENT_ENV] = str(os.getpid())
    return env


def run_trial_process(args: list[str], env: dict[str, str], own_folder: bool = False) -> dict:
    """Runs one trial to its end (also inside a Ray task): exit code, stdout, stderr's tail.
    An interrupt is passed on to the trial, which then marks its runs KILLED. With
    `own_folder` it works in a scratch folder of its own, as on a machine of its own: what
    another try needs comes from the tracking server, not from files left here."""
    started = time.perf_counter()
    env = {**os.environ, **env, PARENT_ENV: str(os.getpid())}
    cwd = tempfile.mkdtemp(prefix="mbrl-trial-") if own_folder else None
    try:
        with tempfile.TemporaryFile(mode="w+") as err:
            process = subprocess.Popen([sys.executable, "-m", "mbrl_cli", *args], env=env,
                                       stdout=subprocess.PIPE, stderr=err, text=True,
                                       cwd=cwd)  # fmt: skip
            try:
                out, _ = process.communicate()
            except BaseException:
                _interrupt(process)
                raise
            err.seek(0)
            tail = err.read()[-4000:]
    finally:
        if cwd is not None:
            shutil.rmtree(cwd, ignore_errors=True)
    return {"returncode": process.returncode, "stdout": out, "stderr_tail": tail,
            "wall_s": time.perf_counter() - started}  # fmt: skip


def _interrupt(process: subprocess.Popen) -> None:
    if process.poll() is not None:
        return
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


class Executor(Protocol):
    name: str

    def run(self, trials: list[Trial], on_done: OnDone) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class LocalExecutor:
    """Trials in parallel processes on this machine, `workers` at a time."""

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._running: dict[subprocess.Popen, tuple[Trial, float, object]] = {}

    def run(self, trials: list[Trial], on_done: OnDone) -> None:
        pending = deque(trials)
        while pending or self._running:
            while pending and len(self._running) < self.workers:
                trial = pending.popleft()
                err = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115  (closed when it ends)
                process = subprocess.Popen(
                    [sys.executable, "-m", "mbrl_cli", *trial.args], env=trial_env(trial.threads),
                    stdout=subprocess.PIPE, stderr=err, text=True,
                )  # fmt: skip
                self._running[process] = (trial, time.perf_counter(), err)
            for process in [p for p in self._running if p.poll() is not None]:
                trial, started, err = self._running.pop(process)
                out = process.stdout.read() if process.stdout else ""
                err.seek(0)  # type: ignore[attr-defined]
                tail = err.read()[-4000:]  # type: ignore[attr-defined]
                err.close()  # type: ignore[attr-defined]
                again = on_done(TrialOutcome(trial, process.returncode, out, tail,
                                             time.perf_counter() - started))  # fmt: skip
                if again is not None:
                    pending.append(again)
            time.sleep(POLL_S)

    def stop(self) -> None:
        for process in self._running:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE_S
        for process in self._running:
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()

    def close(self) -> None:
        pass


class RayExecutor:
    """Each trial is a Ray task on the cluster at `address` (a local Ray when None)."""

    name = "ray"

    def __init__(self, workers: int, address: str | None, threads: int) -> None:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise UserError("--executor ray needs Ray: pip install -e '.[ray]'") from None
        self.workers = workers
        self.address = address
        self.threads = threads
        self._refs: dict = {}

    @property
    def is_local(self) -> bool:
        return self.address in (None, "local")

    def _init(self) -> None:
        import ray

        if ray.is_initialized():
            return
        if self.is_local:
            ray.init(num_cpus=self.workers * self.threads, include_dashboard=False,
                     object_store_memory=100 * 1024**2, log_to_driver=False)  # fmt: skip
        else:
            ray.init(address=self.address, log_to_driver=False)

    def run(self, trials: list[Trial], on_done: OnDone) -> None:
        # Ray's driver prints its cluster's news ("(raylet) Raylet is terminated") to stdout,
        # which is the sweep's id or JSON for scripts: send them to stderr
        with contextlib.redirect_stdout(sys.stderr):
            self._run(trials, on_done)

    def _run(self, trials: list[Trial], on_done: OnDone) -> None:
        import ray
        from ray.exceptions import RayError, RayTaskError, TaskCancelledError

        self._init()
        # Ray does not retry: a retry is a new trial (`--resume` of its run), decided by the
        # sweep; each trial works in a folder of its own, as it would on another node
        task = ray.remote(num_cpus=self.threads, max_retries=0)(run_trial_process)

        def submit(trial: Trial) -> None:
            self._refs[task.remote(list(trial.args), _portable_env(trial.threads), True)] = trial

        for trial in trials:
            submit(trial)
        while self._refs:
            done, _ = ray.wait(list(self._refs), num_returns=1)
            trial = self._refs.pop(done[0])
            try:
                result = ray.get(done[0])
            except (RayTaskError, TaskCancelledError) as exc:  # raised in the task, or stopped
                result = {"returncode": 1, "stdout": "", "stderr_tail": f"ray: {exc}"[-4000:]}
            except RayError as exc:  # the task's worker or node died under it
                result = {"returncode": 1, "stdout": "", "lost": True,
                          "stderr_tail": f"ray: {type(exc).__name__}: {exc}"[-4000:]}  # fmt: skip
            outcome = TrialOutcome(trial, result["returncode"], result["stdout"],
                                   result["stderr_tail"], result.get("wall_s", 0.0),
                                   {"lost": result.get("lost", False)})  # fmt: skip
            again = on_done(outcome)
            if again is not None:
                submit(again)

    def stop(self) -> None:
        import ray

        with contextlib.redirect_stdout(sys.stderr):
            self._stop(ray)

    def _stop(self, ray: Any) -> None:
        for ref in self._refs:
            ray.cancel(ref)  # a KeyboardInterrupt inside the task: the trial marks itself KILLED
        if self._refs:
            ray.wait(list(self._refs), num_returns=len(self._refs), timeout=STOP_GRACE_S)

    def close(self) -> None:
        import ray

        if ray.is_initialized():  # a local Ray ends; from a cluster, the driver disconnects
            with contextlib.redirect_stdout(sys.stderr):
                ray.shutdown()


def _portable_env(threads: int) -> dict[str, str]:
    """What a trial needs from this shell, on whichever node runs it."""
    keep = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "MLFLOW_TRACKING_URI", "PATH")
    env = {k: v for k, v in os.environ.items() if k in keep}
    env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    return env


EXECUTORS: dict[str, Callable[[int, int, str | None], Executor]] = {
    "local": lambda workers, threads, address: LocalExecutor(workers),
    "ray": lambda workers, threads, address: RayExecutor(workers, address, threads),
}


def make_executor(name: str, workers: int, threads: int, ray_address: str | None) -> Executor:
    if name not in EXECUTORS:
        known = ", ".join(EXECUTORS)
        raise UserError(f"--executor: unknown executor '{name}' (known: {known})")
    return EXECUTORS[name](workers, threads, ray_address)
