"""Progress that says how long: on a terminal each loop draws a bar with its rate and ETA
after the pipeline's pass; piped output carries no bar at all."""

from __future__ import annotations

import os
import pty
import re
import subprocess
import sys
from pathlib import Path

from tests.conftest import TINY

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _run(tmp_path: Path, on_terminal: bool) -> str:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    command = [sys.executable, "-m", "mbrl_cli", "run", "quickstart", *TINY,
               "loop.env_steps=400", "collect.steps=100", "--tracking-uri", uri]  # fmt: skip
    env = dict(os.environ, COLUMNS="160", TERM="xterm")
    if not on_terminal:
        done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        return done.stderr
    leader, follower = pty.openpty()
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=follower)
    os.close(follower)
    chunks = []
    while True:
        try:
            chunk = os.read(leader, 65536)
        except OSError:  # the terminal closed: the process is done
            break
        if not chunk:
            break
        chunks.append(chunk)
    assert process.wait(timeout=300) == 0
    os.close(leader)
    return ANSI.sub("", b"".join(chunks).decode(errors="replace").replace("\r", "\n"))


def test_a_terminal_shows_rate_eta_and_the_pass(tmp_path: Path) -> None:
    screen = _run(tmp_path, on_terminal=True)
    assert re.search(r"pass 1/2 · 200/400 real steps\s+collect", screen)
    assert re.search(r"fit-model .* updates/s eta \d:\d\d:\d\d", screen)
    assert re.search(r"evaluate .* steps/s eta", screen)


def test_piped_output_has_no_bars(tmp_path: Path) -> None:
    err = _run(tmp_path, on_terminal=False)
    assert not re.search(r"/s eta (\d|-)", err)  # no bar's rate and ETA
    assert "time " in err  # the summary's share line is there
