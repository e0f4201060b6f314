"""The `dem` command line: help, version, `dem check`, and one-line errors with exit code 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
import types
from pathlib import Path

import pytest

from dem.cli import main
from dem.config import config_from_dict, load_config

REPO = Path(__file__).resolve().parents[1]
# DEM run configs; calibration experiment configs (with an [experiment] table) are bayescal's
EXPERIMENTS = [p for p in sorted((REPO / "experiments").glob("*.toml"))
               if "particles" in tomllib.loads(p.read_text())]  # DEM configs (not bayescal's files)


def _python(*args: str) -> subprocess.CompletedProcess:
    """Run `python ARGS` from the checkout, as a user would."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=120
    )


def _dem(*args: str) -> subprocess.CompletedProcess:
    """Run the `dem` command line (`python -m dem.cli ARGS`)."""
    return _python("-m", "dem.cli", *args)


def _assert_one_line_error(proc: subprocess.CompletedProcess, *words: str) -> None:
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dem: error: ")
    for word in words:
        assert word in lines[0]


def test_help_exits_zero():
    proc = _dem("--help")
    assert proc.returncode == 0
    assert "run" in proc.stdout and "check" in proc.stdout


def test_python_dash_m_dem_works():
    proc = _python("-m", "dem", "run", "--help")
    assert proc.returncode == 0
    for option in ("--out", "--threads", "--seed", "--vtk-every", "--no-progress"):
        assert option in proc.stdout


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.startswith("dem ")


@pytest.mark.parametrize("command", ["check", "run"])
def test_bad_config_gives_one_line_naming_the_field(tmp_path, command):
    bad = tmp_path / "bad.toml"
    bad.write_text("[particle_particle]\nstatic_friction = -0.1\n")
    out = tmp_path / "out"
    args = [command, str(bad)] + (["--out", str(out)] if command == "run" else [])
    _assert_one_line_error(_dem(*args), "particle_particle.static_friction = -0.1", "[0, 10]")
    assert not out.exists()  # stopped before any compute


def test_unknown_key_suggests_the_name(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry]\noutlet_diamter_m = 0.035\n")
    _assert_one_line_error(_dem("check", str(bad)), "geometry.outlet_diamter_m", "geometry.outlet_diameter_m")


def test_missing_file_and_invalid_toml(tmp_path):
    _assert_one_line_error(_dem("check", str(tmp_path / "nope.toml")), "nope.toml")
    bad = tmp_path / "broken.toml"
    bad.write_text("[particles\ncount = 10\n")
    _assert_one_line_error(_dem("check", str(bad)), "broken.toml", "invalid TOML")


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.name)
def test_check_prints_the_resolved_config(path, capsys):
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("# config OK:")
    assert config_from_dict(tomllib.loads(out)) == load_config(path)
    assert main(["check", "--json", str(path)]) == 0
    assert config_from_dict(json.loads(capsys.readouterr().out)) == load_config(path)


def test_check_does_not_import_the_solver():
    code = (
        "import sys; from dem.cli import main; "
        f"main(['check', {str(EXPERIMENTS[0])!r}]); "
        "print(sorted(m for m in ('numba', 'dem.silo', 'dem.engine') if m in sys.modules))"
    )
    proc = _python("-c", code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"


# --------------------------------------------------------------------------- `dem run`, stand-in solver


def _fake_silo(monkeypatch, status: str, calls: list) -> None:
    """Replace dem.silo by a stand-in whose run_silo records its arguments and returns `status`."""

    def run_silo(cfg, **kwargs):
        calls.append({"cfg": cfg, **kwargs})
        if status == "ok":
            summary = {"rate_kg_s": 0.4712, "rate_stderr_kg_s": 0.0031}
            return types.SimpleNamespace(status="ok", reason="", summary=summary)
        return types.SimpleNamespace(status="failed", reason="NaN in positions", summary={})

    monkeypatch.setitem(sys.modules, "dem.silo", types.SimpleNamespace(run_silo=run_silo))


def test_run_prints_the_rate_and_passes_the_options(monkeypatch, tmp_path, capsys):
    calls: list = []
    _fake_silo(monkeypatch, "ok", calls)
    tiny = REPO / "experiments" / "tiny-silo.toml"
    args = ["--out", str(tmp_path), "--threads", "2", "--seed", "7", "--vtk-every", "100", "--no-progress"]
    code = main(["run", str(tiny), *args])
    assert code == 0
    assert "rate = 0.4712 ± 0.0031 kg/s" in capsys.readouterr().out
    (call,) = calls
    assert call["cfg"].run.seed == 7 and call["seed"] == 7
    assert call["out_dir"] == tmp_path and call["threads"] == 2
    assert call["vtk_every"] == 100 and call["progress"] is False


def test_run_failed_exits_one_with_the_reason(monkeypatch, tmp_path, capsys):
    _fake_silo(monkeypatch, "failed", [])
    code = main(["run", str(REPO / "experiments" / "tiny-silo.toml"), "--out", str(tmp_path)])
    assert code == 1
    assert "NaN in positions" in capsys.readouterr().err


# --------------------------------------------------------------------------- `dem run`, bad input (issue 13)

TINY = REPO / "experiments" / "tiny-silo.toml"


@pytest.mark.parametrize(
    "option, value, words",
    [
        ("--threads", "0", ("--threads = 0", "[1, ")),
        ("--threads", "two", ("--threads", "invalid int value")),
        *[("--checkpoint-every", v, ("--checkpoint-every", "finite number of seconds > 0"))
          for v in ("inf", "nan", "0", "-0.01")],
        ("--seed", "-1", ("--seed", ">= 0")),
        ("--seed", str(2**32), ("run.seed = 4294967296", "[0, 4294967295]")),
        ("--vtk-every", "0", ("--vtk-every", ">= 1")),
        ("--vtk-every", "-5", ("--vtk-every", ">= 1")),
    ],
)
def test_run_refuses_bad_options_in_one_line(tmp_path, option, value, words):
    out = tmp_path / "out"
    proc = _dem("run", str(TINY), "--out", str(out), f"{option}={value}", "--no-progress")
    _assert_one_line_error(proc, *words)
    assert not out.exists()  # refused before the output folder, let alone any compute


def test_run_refuses_more_threads_than_numba_may_use(tmp_path):
    # NUMBA_NUM_THREADS caps numba.set_num_threads; the environment variable sets it on any machine
    env = {**os.environ, "PYTHONPATH": str(REPO), "NUMBA_NUM_THREADS": "1"}
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "dem.cli", "run", str(TINY), "--out", str(out), "--threads", "2"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    _assert_one_line_error(proc, "--threads = 2", "must be an integer in [1, 1]", "NUMBA_NUM_THREADS")
    assert not out.exists()


def test_run_refuses_one_thread_above_the_cores_before_loading_the_solver(monkeypatch, tmp_path, capsys):
    import numba

    calls: list = []
    _fake_silo(monkeypatch, "ok", calls)
    limit = numba.config.NUMBA_NUM_THREADS
    assert main(["run", str(TINY), "--out", str(tmp_path / "out"), "--threads", str(limit + 1)]) == 2
    assert f"must be an integer in [1, {limit}]" in capsys.readouterr().err
    assert calls == []
    assert main(["run", str(TINY), "--out", str(tmp_path / "out"), "--threads", str(limit)]) == 0
    assert calls[0]["threads"] == limit


def test_run_into_a_folder_that_cannot_exist_stops_before_compute(monkeypatch, tmp_path, capsys):
    # a folder under a regular file can never be created, whoever runs the test (root included)
    calls: list = []
    _fake_silo(monkeypatch, "ok", calls)
    (tmp_path / "somefile").write_text("")
    out = tmp_path / "somefile" / "sub"
    assert main(["run", str(TINY), "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"dem: error: --out {out}: cannot write the outputs there")
    assert calls == []  # the solver was never called


def test_run_into_a_read_only_folder_stops_before_compute(monkeypatch, tmp_path, capsys):
    calls: list = []
    _fake_silo(monkeypatch, "ok", calls)
    read_only = tmp_path / "read-only"
    read_only.mkdir()
    read_only.chmod(0o555)
    try:
        if os.access(read_only, os.W_OK):
            pytest.skip("permission bits do not stop this user (root) from writing; see the somefile/sub test")
        assert main(["run", str(TINY), "--out", str(read_only)]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith(f"dem: error: --out {read_only}: cannot write the outputs there")
        assert main(["run", str(TINY), "--out", str(read_only / "sub")]) == 2  # nor create a folder in it
        assert calls == []
    finally:
        read_only.chmod(0o755)


def test_check_and_run_refuse_an_unstable_time_step(tmp_path):
    # the user's case: dt_s = 1e-3 is ~70x the tiny silo's stability limit of 1.47e-5 s
    config = tmp_path / "unstable.toml"
    config.write_text(TINY.read_text().replace("dt_fraction_of_rayleigh = 0.2", "dt_s = 1e-3"))
    out = tmp_path / "out"
    for proc in (_dem("check", str(config)), _dem("run", str(config), "--out", str(out))):
        _assert_one_line_error(proc, "run.dt_s = 0.001", "above the stability limit 1.472e-05 s",
                               "use run.dt_s <= 1.472e-05")
    assert not out.exists()
