"""Bad input to the CLI and the config: one-line errors, exit code 2, before any work."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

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


def test_one_error_prefix_for_the_parser_and_the_handlers(tmp_path, capsys):
    # a parser error: argparse's usage, then "davs grid: error: ..."
    assert _exit_code(["grid", "--cpus-per-trial", "0"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("usage: davs grid ")
    assert err[-1] == "davs grid: error: argument --cpus-per-trial: must be >= 1, got 0"
    # a handler error (a bad file named on the command line): the same prefix, one line
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\nretries = = 2\n")
    assert _exit_code(["grid", "--plan", str(bad)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"davs grid: error: plan {bad}: not valid TOML")


@pytest.mark.parametrize("argv,prefix", [
    (["evaluate", "--episodes", "1"], "davs evaluate: error: give exactly one of"),
    (["deploy"], "davs deploy: error: give --checkpoint and --out"),
    (["finetune", "--out", "o"], "davs finetune: error: give --checkpoint"),
    (["calibrate-handeye", "--poses", "2", "--out", "o.toml"],
     "davs calibrate-handeye: error: --poses must be at least 3"),
    (["report", "--runs", "none", "--out", "o"], "davs report: error: "),
    (["train", "--init-from", "none", "--steps", "8", "--out", "o"], "davs train: error: "),
])
def test_every_handler_names_its_subcommand(tmp_path, capsys, monkeypatch, argv, prefix):
    monkeypatch.chdir(tmp_path)
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(prefix), err


def test_evaluate_refuses_one_file_for_out_and_trace(tmp_path, capsys, monkeypatch):
    import davs.experiments.evaluate as ev

    def no_episode(*a, **k):
        raise AssertionError("an episode ran")

    monkeypatch.setattr(ev, "run_episode", no_episode)
    x = tmp_path / "x"
    assert _exit_code(["evaluate", "--policy", "oracle", "--episodes", "1", "--out", str(x),
                       "--trace", str(x)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out and --trace name the same file" in err
    assert not x.exists()
    # one file under two names (a link to a trace kept from before)
    x.write_bytes(b"old trace")
    (tmp_path / "link").symlink_to(x)
    assert _exit_code(["evaluate", "--policy", "oracle", "--episodes", "1", "--out",
                       str(tmp_path / "link"), "--trace", str(x)]) == 2
    assert x.read_bytes() == b"old trace"
    with pytest.raises(ValueError, match="out and trace are the same file"):
        ev.evaluate(policy="oracle", episodes=1, out=x, trace=tmp_path / "." / "x")


_HOLD_ALONE = """
import importlib.util, os, signal, sys
spec = importlib.util.spec_from_file_location("boot", sys.argv[1])
boot = importlib.util.module_from_spec(spec)
spec.loader.exec_module(boot)
boot._started_as_command = lambda: True
# A parent may hand SIGINT down ignored (pytest-xdist's workers, `cmd &` in a script), and
# Python then installs no default_int_handler: start from what an interactive shell gives.
signal.signal(signal.SIGINT, signal.default_int_handler)
before = set(sys.modules)
boot.hold_if_command()
print(sorted(set(sys.modules) - before))
os.kill(os.getpid(), signal.SIGINT)  # held: no KeyboardInterrupt
flag = boot.take()
print(flag.requested, flag.signal == signal.SIGINT)
flag.uninstall()
print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)
"""


def test_the_commands_hold_on_ctrl_c_imports_nothing_and_hands_its_signal_over():
    """``davs._boot``'s hold comes before any import of the command: an import before it
    (``logging`` and ``signal`` for the stop flag, some 50 ms on a loaded machine) was a
    window in which Ctrl-C was a traceback. The signal it caught reaches the command's stop
    flag, whose uninstall restores the handler from before the hold."""
    import davs._boot

    p = subprocess.run([sys.executable, "-c", _HOLD_ALONE, davs._boot.__file__],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines() == ["[]", "True True", "True"], p.stdout
    # the package's first statement installs it
    body = ast.parse(Path(davs._boot.__file__).with_name("__init__.py").read_text()).body
    assert ast.unparse(body[1]) == "from davs import _boot"  # body[0]: the docstring
    assert ast.unparse(body[2]) == "_boot.hold_if_command()"


def _sig_caught(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler for ``signum`` (Linux: SigCgt in /proc)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) & (1 << (signum - 1)))
    except OSError:
        pass
    return False


def _maps(pid: int, needle: str) -> bool:
    """Whether process ``pid`` has mapped a library whose path holds ``needle``."""
    try:
        with open(f"/proc/{pid}/maps") as fh:
            return needle in fh.read()
    except OSError:
        return False


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="reads /proc")
@pytest.mark.parametrize("argv,moment", [
    # while `import davs` imports numpy, before the command's main() runs
    (["report", "--runs", "{tmp}", "--out", "{tmp}/report"], "numpy"),
    # while the command's modules import (the signal held, then raised by main() itself)
    (["evaluate", "--policy", "oracle", "--episodes", "3"], "held"),
    # in the middle of an episode
    (["evaluate", "--policy", "oracle", "--episodes", "3", "-v"], "episode"),
])
def test_ctrl_c_anywhere_is_one_line_and_exit_130(tmp_path, argv, moment):
    import signal
    import time

    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    # A handler of ours is reset to the default in the child, as in a terminal; an ignored
    # SIGINT (the tests run as a background job of a script) would be inherited.
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        p = subprocess.Popen([sys.executable, "-m", "davs", *argv], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONUNBUFFERED": "1"})
    finally:
        signal.signal(signal.SIGINT, old)
    try:
        deadline = time.time() + 60
        if moment == "episode":
            assert p.stdout.readline().startswith("seed ")  # the first episode ended
            time.sleep(0.3)
        else:
            def ready() -> bool:
                return (_maps(p.pid, "_multiarray_umath") if moment == "numpy"
                        else _sig_caught(p.pid, signal.SIGTERM))
            while time.time() < deadline and p.poll() is None and not ready():
                time.sleep(0.001)
        assert p.poll() is None, "the command ended before the signal"
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert lines[-1] == "interrupted", err
    if moment != "episode":
        assert lines == ["interrupted"]
    assert not (tmp_path / "report").exists()
