"""Trust boundaries (issue 29 items 1-2): a stored simulator is never run unseen (`validate`, `design --refine`),
and the command simulator's files stay inside its run folder (template names, output, summary_file)."""

from __future__ import annotations

import json
import shlex
import sqlite3
import sys
import tempfile
from pathlib import Path

import pytest

from bayescal.cli import main
from bayescal.errors import BayescalError

# A stand-in for a DEM code: writes a mass record falling at 1e-4 * density * (1 - 0.5 friction) kg/s, and
# leaves a mark in the folder given, so a test can see that it ran.
FAKE = '''
import pathlib, sys
friction, density = float(sys.argv[1]), float(sys.argv[2])
pathlib.Path(sys.argv[3], "ran").touch()
rate = 1e-4 * density * (1 - 0.5 * friction)
with open("mass.csv", "w") as f:
    f.write("time_s,mass_kg\\n")
    for k in range(51):
        f.write(f"{k / 50},{max(0.0, 0.5 - rate * k / 50)}\\n")
'''


def experiment(folder: Path, options: str = "") -> Path:
    (folder / "fake.py").write_text(FAKE)
    (folder / "in.fake").write_text("friction = {friction}\n")
    p = folder / "cmd.toml"
    p.write_text(f'''
[experiment]
name = "cmd"

[simulator]
name = "command"

[simulator.options]
command = [{json.dumps(sys.executable)}, {json.dumps(str(folder / "fake.py"))}, "{{friction}}", "{{density}}", "{{marks}}"]
values = {{marks = {json.dumps(str(folder))}}}
{options}

[parameters.friction]
low = 0.1
high = 0.6

[parameters.density]
low = 1500.0
high = 3000.0

[measurement]
rate_kg_s = 0.2
sigma_kg_s = 0.01

[design]
n = 8
seed = 3

[fit]
walkers = 8
block_steps = 50
max_steps = 100
ensembles = 2
gp_restarts = 1
prior_draws = 200
''')
    return p


@pytest.fixture(autouse=True)
def scratch(tmp_path, monkeypatch):
    folder = tmp_path / "scratch"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


# ---- item 2: run folders confined ---------------------------------------------------------------------
@pytest.mark.parametrize("options,key", [
    ('templates = {"../escape.txt" = "in.fake"}', "simulator.options.templates.../escape.txt"),
    ('templates = {"{tmp}/abs-escape.txt" = "in.fake"}', "simulator.options.templates.{tmp}/abs-escape.txt"),
    ('templates = {"sub/in.txt" = "in.fake"}', "simulator.options.templates.sub/in.txt"),
    ('output = "/etc/hostname"', "simulator.options.output"),
    ('output = "out/../../mass.csv"', "simulator.options.output"),
    ('summary_file = "../summary.json"', "simulator.options.summary_file"),
])
def test_a_file_outside_the_run_folder_is_refused_before_any_run(tmp_path, capsys, options, key):
    options, key = options.replace("{tmp}", str(tmp_path)), key.replace("{tmp}", str(tmp_path))
    cfg = experiment(tmp_path, options)
    assert main(["-q", "design", str(cfg), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"bayescal: error: {cfg}: {key}: "), err
    assert "stays in its run folder" in err[0]
    assert not (tmp_path / "ran").exists() and not (tmp_path / "escape.txt").exists()
    assert not (tmp_path / "abs-escape.txt").exists()
    assert not list(tmp_path.glob("*.sqlite"))  # nothing made


def test_a_subfolder_of_the_run_folder_is_fine_for_the_output(tmp_path):
    from bayescal.campaign.command import escapes_run_folder

    assert escapes_run_folder("out/mass.csv", plain=False) is None
    assert escapes_run_folder("in.txt", plain=True) is None
    assert escapes_run_folder("a..b.txt", plain=True) is None  # dots in a name are not '..'


# ---- item 1: a stored simulator is never run unseen -------------------------------------------------------
@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A command-simulator campaign and its posterior (a few seconds)."""
    folder = tmp_path_factory.mktemp("fitted")
    cfg = experiment(folder)
    assert main(["-q", "design", str(cfg), "--workers", "1", "--no-progress"]) == 0
    post = folder / "post.nc"
    assert main(["-q", "fit", str(cfg), "--out", str(post)]) in (0, 1)
    (folder / "ran").unlink()
    return cfg, post


def _validate(post: Path, out: Path, *extra: str) -> int:
    return main(["-q", "validate", str(post), "--k", "1", "--k-outside", "0", "--workers", "1", "--no-progress",
                 "--out", str(out), *extra])


def test_validate_shows_the_stored_command_and_runs_it_only_when_asked(fitted, tmp_path, capsys):
    cfg, post = fitted
    marks = cfg.parent / "ran"
    assert _validate(post, tmp_path / "v") == 2
    err = capsys.readouterr().err.splitlines()
    program = shlex.join([sys.executable, str(cfg.parent / "fake.py")])
    assert len(err) == 1 and err[0].startswith(f"bayescal: error: {post} names the simulator to run: 'command' "
                                               f"runs the program `{program} "), err
    assert "--experiment CONFIG.toml" in err[0] and "--use-stored-simulator" in err[0]
    assert not marks.exists() and not (tmp_path / "v" / "validation.sqlite").exists()
    assert _validate(post, tmp_path / "v", "--use-stored-simulator") == 0
    assert marks.exists()
    assert "warning: running the stored simulator: 'command' runs the program" in capsys.readouterr().err


def test_validate_runs_the_command_of_the_experiment_file_given(fitted, tmp_path, capsys):
    cfg, post = fitted
    assert _validate(post, tmp_path / "v", "--experiment", str(cfg)) == 0
    assert (cfg.parent / "ran").exists()
    # a file that is not the posterior's experiment (another command) is refused before anything is made
    other = tmp_path / "other"
    other.mkdir()
    capsys.readouterr()
    assert _validate(post, tmp_path / "w", "--experiment", str(experiment(other, 'version = "x"'))) == 2
    err = capsys.readouterr().err
    assert f"--experiment {other / 'cmd.toml'}: not the experiment {post} was fitted on" in err
    assert not (tmp_path / "w" / "validation.sqlite").exists()


def test_refine_vets_a_simulator_the_store_names(fitted, tmp_path, capsys):
    cfg, post = fitted
    store = cfg.parent / "cmd_campaign.sqlite"
    planted = tmp_path / "planted.sqlite"
    planted.write_bytes(store.read_bytes())
    with sqlite3.connect(planted) as db:  # someone else's edit: a module of theirs as the campaign's simulator
        db.execute("UPDATE meta SET value = 'evil_module_xyz:run' WHERE key = 'simulator'")
    assert main(["-q", "design", str(cfg), "--out", str(planted), "--refine", str(post), "--n", "1",
                 "--refine-out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.splitlines()
    # refused before the module is imported (importing it would fail with "cannot import")
    assert len(err) == 1 and "names the simulator to run: 'evil_module_xyz:run' imports and calls" in err[0], err
    assert "--simulator SPEC" in err[0]


def test_a_stored_module_is_judged_before_it_is_imported(toy_experiment):
    from bayescal.campaign.trust import stored_simulator

    kw = dict(source="post.nc", options_from_record=True, hint="h", log=lambda s: None)
    with pytest.raises(BayescalError, match="post.nc names the simulator to run: 'evil_module_xyz:run' imports "
                                            "and calls evil_module_xyz:run; h, or pass --use-stored-simulator"):
        stored_simulator("evil_module_xyz:run", toy_experiment, spec_from_record=True, allowed=False, **kw)
    # bayescal's own callables and the built-in DEM run no program: no flag needed
    assert callable(stored_simulator("bayescal.testing:beverloo_ridge", toy_experiment, spec_from_record=True,
                                     allowed=False, **kw))
    assert callable(stored_simulator("dem", toy_experiment, spec_from_record=True, allowed=False, **kw))
