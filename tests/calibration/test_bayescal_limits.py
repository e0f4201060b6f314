"""Every CLI limit checked before anything is created, and inputs said as what they are (issue 29 item 5):
validate's cores, the scheduler's address and reachability, a read-only store, the fit's step ranges equal to
the TOML's, a CSV with a byte-order mark, a folder given as a file, and the fit window's edges."""

from __future__ import annotations

import logging
import socket
import sqlite3

import numpy as np
import pytest

from bayescal.campaign.runner import available_cores
from bayescal.cli import main

SIM = ["--simulator", "bayescal.testing:beverloo_ridge", "--workers", "1", "--no-progress"]


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture
def posterior(tmp_path, write_experiment):
    cfg = write_experiment(n=10)
    assert main(["-q", "design", str(cfg), *SIM]) == 0
    post = tmp_path / "post.nc"
    assert main(["-q", "fit", str(cfg), "--out", str(post), "--max-steps", "500"]) in (0, 1)
    return post


def test_validate_checks_cores_before_its_store_is_made(posterior, tmp_path, capsys):
    out = tmp_path / "val"
    capsys.readouterr()
    too_many = str(available_cores() + 1)
    for flag in ("--threads-per-run", "--workers"):
        assert main(["validate", str(posterior), "--k", "2", "--out", str(out), "--no-progress", flag, too_many]) == 2
        assert f"{flag} {too_many} exceeds the {available_cores()} cores" in _err_line(capsys)
        assert not (out / "validation.sqlite").exists()  # nothing recorded: the corrected request is not refused
    assert main(["-q", "validate", str(posterior), "--k", "2", "--k-outside", "1", "--out", str(out), "--no-progress",
                 "--workers", "1"]) == 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address,says", [
    ("127.0.0.1", "is not a Dask scheduler address: give HOST:PORT or tcp://HOST:PORT"),
    ("http://127.0.0.1:8786", "is not a Dask scheduler address"),
    ("tcp://127.0.0.1:{port}", "cannot reach the Dask scheduler"),
])
def test_a_scheduler_is_checked_before_the_store_is_made(tmp_path, write_experiment, capsys, address, says):
    address = address.format(port=_free_port())
    assert main(["design", str(write_experiment()), "--scheduler", address, *SIM[:2]]) == 2
    assert says in _err_line(capsys)
    assert not (tmp_path / "toy_campaign.sqlite").exists()


def test_dask_logging_is_quiet_while_a_campaign_uses_it():
    pytest.importorskip("distributed")
    from bayescal.campaign.runner import _quiet_dask

    client = logging.getLogger("distributed.client")
    before = client.level
    saved = _quiet_dask()
    try:
        assert not client.isEnabledFor(logging.ERROR) and not logging.getLogger("tornado.application").isEnabledFor(
            logging.ERROR)
    finally:
        for lg, level in saved.items():
            lg.setLevel(level)
    assert client.level == before


def test_a_read_only_store_is_said_read_only(tmp_path, write_experiment, capsys, monkeypatch):
    cfg = write_experiment(n=4)
    assert main(["-q", "design", str(cfg), *SIM]) == 0
    import bayescal.campaign.store as store_module

    real = sqlite3.connect

    def read_only(database, *a, **kw):  # the store on a read-only mount (root writes past file modes)
        if not kw.get("uri"):
            database, kw["uri"] = f"file:{database}?mode=ro", True
        return real(database, *a, **kw)

    monkeypatch.setattr(store_module.sqlite3, "connect", read_only)
    assert main(["design", str(cfg), "--n", "6", *SIM]) == 2
    line = _err_line(capsys)
    assert "toy_campaign.sqlite: the campaign store is read-only" in line and "corrupted" not in line


def test_the_fit_steps_have_the_ranges_of_the_toml(tmp_path, write_experiment, capsys):
    from bayescal.experiment.config import MIN_FIT_STEPS, load_experiment
    from bayescal.errors import ExperimentConfigError

    cfg = write_experiment()
    for flag in ("--max-steps", "--block-steps"):
        with pytest.raises(SystemExit):
            main(["fit", str(cfg), flag, str(MIN_FIT_STEPS - 1)])
        assert f"{flag}: must be >= {MIN_FIT_STEPS}" in _err_line(capsys)
    bad = write_experiment("bad.toml")
    bad.write_text(bad.read_text().replace("max_steps = 2000", f"max_steps = {MIN_FIT_STEPS - 1}"))
    with pytest.raises(ExperimentConfigError, match=f"fit.max_steps.*{MIN_FIT_STEPS}"):
        load_experiment(bad)
    # fewer steps than the block between convergence checks: refused, as the TOML refuses it (block_steps 500)
    assert main(["-q", "design", str(cfg), *SIM]) == 0
    assert main(["fit", str(cfg), "--max-steps", "100", "--out", str(tmp_path / "p.nc")]) == 2
    assert "--max-steps 100 is below the 500 steps between convergence checks" in _err_line(capsys)


def test_a_csv_with_a_byte_order_mark_is_read(tmp_path):
    from bayescal.experiment.measurement_files import read_record

    p = tmp_path / "cell.csv"
    p.write_bytes("time_s,mass_kg\n0,1.0\n0.1,0.9\n0.2,0.8\n".encode("utf-8-sig"))
    t, m = read_record(p)
    assert t.tolist() == [0.0, 0.1, 0.2] and m.tolist() == [1.0, 0.9, 0.8]


def test_a_folder_given_as_a_file_is_named_a_folder(tmp_path, capsys):
    from bayescal.errors import BayescalError
    from bayescal.experiment.measurement_files import read_record

    for name in ("x.toml", "p.nc"):
        (tmp_path / name).mkdir()
    assert main(["fit", str(tmp_path / "x.toml")]) == 2
    assert "x.toml: a folder, not an experiment config (.toml) file" in _err_line(capsys)
    assert main(["plot", str(tmp_path / "p.nc"), "--out", str(tmp_path / "o")]) == 2
    assert "p.nc is a folder, not a posterior file" in _err_line(capsys)
    with pytest.raises(BayescalError, match="x.toml is a folder, not a CSV file"):
        read_record(tmp_path / "x.toml")


def test_a_time_window_includes_its_edge_records():
    from dem.analysis import emptying_rate

    # records at 200 Hz with their times summed in floating point: 0.04999999999999999, 0.15000000000000002
    t = np.cumsum(np.full(60, 0.005)) - 0.005
    assert t[10] != 0.05 and t[30] != 0.15
    fit = emptying_rate(t, 1.0 - 0.3 * t, time_window_s=(0.05, 0.15))
    assert fit.n_points == 21 and fit.t_start_s == pytest.approx(0.05) and fit.t_end_s == pytest.approx(0.15)
    assert fit.rate_kg_s == pytest.approx(0.3)
