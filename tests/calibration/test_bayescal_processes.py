"""No process outlives a campaign (issue 29 item 4): `bayescal design --workers 2` with the command simulator
(a tiny Python script that sleeps) interrupted by SIGINT / SIGTERM ends every command's process group before it
exits 130, and a parent killed with -9 takes its pool workers and their commands with it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bayescal_helpers import PY, REPO, subprocess_env

from bayescal.campaign.runner import available_cores

pytestmark = pytest.mark.skipif(available_cores() < 2 or not Path("/proc").is_dir(),
                                reason="needs 2 cores (2 workers) and /proc")

# the "simulator": records its pid and its parent's (the pool worker), then sleeps far past the test
SLEEPER = '''
import os, sys, time
tmp = os.path.join(sys.argv[1], f"{os.getpid()}.tmp")
with open(tmp, "w") as f:
    f.write(str(os.getppid()))
os.rename(tmp, tmp[:-4] + ".pid")
time.sleep(120)
'''


def _experiment(tmp: Path) -> Path:
    (tmp / "sleeper.py").write_text(SLEEPER)
    pids = tmp / "pids"
    pids.mkdir()
    p = tmp / "sleep.toml"
    p.write_text(f'''
[experiment]
name = "sleep"

[simulator]
name = "command"

[simulator.options]
command = [{json.dumps(sys.executable)}, {json.dumps(str(tmp / "sleeper.py"))}, "{{pids}}", "{{friction}}", "{{seed}}"]
values = {{pids = {json.dumps(str(pids))}}}

[parameters.friction]
low = 0.1
high = 0.6

[measurement]
rate_kg_s = 0.2
sigma_kg_s = 0.01

[design]
n = 4
''')
    return p


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"  # a zombie has ended; only its exit status is left


def _start_with_two_commands_running(tmp: Path) -> tuple[subprocess.Popen, dict[int, int]]:
    cfg = _experiment(tmp)
    (tmp / "scratch").mkdir()
    # started with SIGINT at its default, as from a terminal: a child inherits an ignored SIGINT (pytest run in
    # the background of a non-interactive shell has it ignored), and Python then installs no KeyboardInterrupt
    # handler, so the interrupt this test sends would never arrive
    proc = subprocess.Popen([PY, "-m", "bayescal", "-q", "design", str(cfg), "--workers", "2", "--no-progress"],
                            cwd=REPO, env=subprocess_env(TMPDIR=str(tmp / "scratch")), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while len(list((tmp / "pids").glob("*.pid"))) < 2:
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.05)
    commands = {int(f.stem): int(f.read_text()) for f in (tmp / "pids").glob("*.pid")}  # pid -> its worker
    assert len(set(commands.values())) == 2  # one command in each of the two workers
    return proc, commands


def _kill_all(pids) -> None:
    for pid in pids:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_campaign_ends_its_commands_before_exit_130(tmp_path, sig):
    proc, commands = _start_with_two_commands_running(tmp_path)
    everyone = [*commands, *commands.values()]
    try:
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 130
        assert err.splitlines() == ["bayescal: interrupted (completed runs are kept; rerun the same command to "
                                    "resume)"], err
        # at exit, not later: the commands' process groups and the workers are gone
        assert [pid for pid in everyone if _alive(pid)] == []
    finally:
        _kill_all(everyone)
    assert not list((tmp_path / "scratch").iterdir())  # and the runs' scratch folders with them


def test_workers_and_their_commands_end_when_the_parent_is_killed(tmp_path):
    proc, commands = _start_with_two_commands_running(tmp_path)
    everyone = [*commands, *commands.values()]
    try:
        proc.kill()  # kill -9: no handler runs in the parent
        proc.wait(timeout=10)
        deadline = time.time() + 10
        while any(_alive(pid) for pid in everyone) and time.time() < deadline:
            time.sleep(0.05)
        assert [pid for pid in everyone if _alive(pid)] == []
    finally:
        _kill_all(everyone)

