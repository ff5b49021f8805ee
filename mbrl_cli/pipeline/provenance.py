"""What makes a run reproducible from its MLflow record: config hash, code and versions."""

from __future__ import annotations

import functools
import hashlib
import platform
import subprocess
from importlib import metadata
from pathlib import Path

from mbrl_cli import __version__
from mbrl_cli.config import config_hash
from mbrl_cli.config.schema import RunConfig
from mbrl_cli.tracking import tags as tag

TRACKED_PACKAGES = ("torch", "gymnasium", "gymnasium-robotics", "mujoco", "mlflow", "numpy")
_SOURCE_DIR = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(_SOURCE_DIR), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_state() -> dict[str, str]:
    """Commit and dirty flag of the source tree mbrl runs from, when it is a git tree."""
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return {}
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return {tag.GIT_COMMIT: commit, tag.GIT_DIRTY: str(bool(dirty)).lower()}


@functools.cache
def code_digest() -> str:
    """A hash of mbrl's own Python source: the code version a cached stage
    result is valid for, the same whether mbrl runs from a git tree or an installed wheel."""
    digest = hashlib.sha256()
    for path in sorted(_SOURCE_DIR.rglob("*.py")):
        digest.update(str(path.relative_to(_SOURCE_DIR)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


@functools.cache
def cpu_name() -> str:
    """The CPU's model name: one seed at one thread count repeats bit for bit on the same
    CPU, not always on another one (its kernels round differently)."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine() or "unknown"


def package_versions() -> dict[str, str]:
    versions = {tag.VERSION: __version__}
    for package in TRACKED_PACKAGES:
        try:
            versions[tag.version_tag(package)] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[tag.version_tag(package)] = "absent"
    return versions


def run_tags(config: RunConfig, preset: str) -> dict[str, str]:
    import torch

    return {
        tag.THREADS: str(torch.get_num_threads()),
        tag.CPU: cpu_name(),
        tag.PRESET: preset,
        tag.CONFIG_HASH: config_hash(config),
        tag.PIPELINE_NAME: config.pipeline,
        tag.CODE_DIGEST: code_digest(),
        **git_state(),
        **package_versions(),
    }
