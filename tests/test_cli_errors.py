"""Bad input to the CLI and the config: one-line errors, exit code 2, before any work."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from davs import __version__
from davs.cli import main
from davs.envs.config import CubeBagConfig


def _exit_code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse errors
        return int(exc.code)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["demo", "--episodes", "0"], "--episodes: must be >= 1, got 0"),
        (["demo", "--seed", "-1"], "--seed/--seed-start: must be >= 0, got -1"),
        (["demo", "--episodes", "two"], "'two' is not an integer"),
        (["record", "--policy", "oracle", "--seed", "-1", "--out", "x"], "--seed: must be >= 0"),
        (["bench", "env", "--steps", "0"], "--steps: must be >= 1, got 0"),
        (["bench", "env", "--steps", "-1"], "--steps: must be >= 1, got -1"),
        (["bench", "env", "--resets", "0"], "--resets: must be >= 1, got 0"),
        (["train", "--n-steps", "0", "--out", "x"], "--n-steps: must be >= 1, got 0"),
        (["evaluate", "--policy", "oracle", "--episodes", "0"], "--episodes: must be >= 1"),
        (["probe-task", "--episodes", "0"], "--episodes: must be >= 1"),
        (["demo", "--camera-birth", "sometimes"], "invalid choice: 'sometimes'"),
    ],
)
def test_bad_numbers_and_choices_exit_2_with_one_line(capsys, argv, needle):
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_out_paths_are_checked_before_the_work(tmp_path, capsys):
    a_file = tmp_path / "taken.txt"
    a_file.write_text("x")
    assert _exit_code(["demo", "--out", str(a_file)]) == 2
    assert "is a file; --out takes a folder" in capsys.readouterr().err
    assert _exit_code(["evaluate", "--policy", "oracle", "--out", str(tmp_path)]) == 2
    assert "argument --out: " + str(tmp_path) + " is a folder, not a file" in \
        capsys.readouterr().err
    # under an existing file: no folder can be made there
    assert _exit_code(["report", "--runs", ".", "--out", str(a_file / "sub")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert _exit_code(["evaluate", "--policy", "oracle", "--out", "/proc/davs/x.json"]) == 2
    assert "cannot write in /proc" in capsys.readouterr().err


def test_demo_bad_mesh_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0\n")
    code = _exit_code(["demo", "--bag-mesh", str(bad), "--episodes", "1", "--no-video",
                       "--out", str(tmp_path / "demo")])
    err = capsys.readouterr().err
    assert code == 2 and "malformed" in err and "Traceback" not in err
    assert not (tmp_path / "demo" / "episodes.json").exists()


def test_version_and_python_m(capsys):
    assert _exit_code(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"davs {__version__}"
    out = subprocess.run([sys.executable, "-m", "davs", "--version"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == f"davs {__version__}"


def test_config_rejects_a_file_descriptor_and_bad_ranges():
    with pytest.raises(ValueError, match="bag_mesh must be a path"):
        CubeBagConfig(bag_mesh=2)
    os.fstat(2)  # stderr is still open
    with pytest.raises(ValueError, match="new_elastic_range must be positive"):
        CubeBagConfig(new_elastic_range=(-5.0, 10.0))
    with pytest.raises(ValueError, match="non-negative"):
        CubeBagConfig(new_damping_range=(-0.1, 0.2))
    assert CubeBagConfig(bag_mesh=os.path.join("a", "b.obj")).bag_mesh == "a/b.obj"


@pytest.mark.parametrize("cmd", [["evaluate", "--policy", "oracle", "--episodes", "1"],
                                 ["probe-task", "--episodes", "1"],
                                 ["train", "--steps", "8", "--n-steps", "8", "--n-envs", "1"]])
def test_bag_mesh_means_the_same_everywhere(tmp_path, capsys, cmd):
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0\n")
    extra = ["--out", str(tmp_path / "o")] if cmd[0] == "train" else []
    code = _exit_code([*cmd, *extra, "--bag-mesh", str(bad)])
    err = capsys.readouterr().err
    assert code == 2 and "malformed" in err and "Traceback" not in err, err[-500:]


@pytest.mark.parametrize("cmd", [["demo"], ["probe-task"], ["evaluate", "--policy", "oracle"],
                                 ["deploy"]])
def test_the_scene_seed_flag_has_both_spellings_everywhere(cmd):
    from davs.cli import build_parser

    parser = build_parser()
    a = vars(parser.parse_args([*cmd, "--seed", "7"]))
    b = vars(parser.parse_args([*cmd, "--seed-start", "7"]))
    assert a == b and 7 in a.values()


def test_train_checks_init_from_before_it_makes_the_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert _exit_code(["train", "--init-from", str(tmp_path / "none"), "--steps", "8",
                       "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err
    assert not out.exists()
