"""The scripts in examples/ run, as a reader runs them, and say what they promise.

The env and geometry examples run in a fresh interpreter (``python examples/X.py``), so a
missing import fails here; the checkpoint example runs in-process through ``runpy`` (the
learning stack is already imported by the other tests) on one scene, and, marked slow, in a
fresh interpreter on five scenes against the committed evaluation.
"""

from __future__ import annotations

import json
import os
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
RUN = ROOT / "results" / "v3" / "clean_fixcam_fixee" / "davs_seed1"
#: The committed eval.json was written by the grid's evaluation process; re-run here (on v3
#: or v5, with today's code or that of the commit that wrote it) the same episodes end at
#: the same step, but the shaping differs by up to 0.08 of the some 18 100 (scene 1): the
#: policy's float arithmetic, not the task.
REWARD_TOL = 0.5


def run_script(name: str, *args: str, timeout: float = 300) -> str:
    """``python examples/NAME ARGS`` from the repository root; its stdout."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "src"),
                                                      env.get("PYTHONPATH")]))
    env.setdefault("MPLBACKEND", "Agg")
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{name} exited {proc.returncode}:\n{proc.stderr[-3000:]}"
    return proc.stdout


def test_there_are_examples_and_each_has_a_test() -> None:
    scripts = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert len(scripts) >= 3
    here = Path(__file__).read_text(encoding="utf-8")
    for name in scripts:
        assert f'"{name}"' in here, f"examples/{name} is run by no test in {Path(__file__).name}"
        text = (EXAMPLES / name).read_text(encoding="utf-8")
        assert text.startswith('"""') and "def main(argv" in text


def test_the_docs_link_every_example() -> None:
    """The README lists every example, and the manual page of its subject links it."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    manual = "\n".join(p.read_text(encoding="utf-8") for p in sorted((ROOT / "docs").glob("*.md")))
    for p in EXAMPLES.glob("*.py"):
        assert f"(examples/{p.name})" in readme, f"README.md does not link examples/{p.name}"
        assert f"(../examples/{p.name})" in manual, f"no page of docs/ links examples/{p.name}"


def test_env_benchmark_runs_a_random_episode_and_prints_spaces_and_info_keys() -> None:
    out = run_script("env_benchmark.py", "--max-steps", "4", "--image-size", "36")
    assert "observation space: Dict(" in out and "'image': Box(0, 255, (2, 36, 36), uint8)" in out
    assert "action space:      Box(-1.0, 1.0, (5,), float32)" in out
    keys = next(line for line in out.splitlines() if line.startswith("info keys at a step:"))
    for key in ("potential", "mouth_area", "success", "sim_failure", "reward_terms"):
        assert key in keys
    assert "'steps': 4" in out and "'truncated': True" in out and "'sim_failure': None" in out


def test_davs_geometry_builds_walks_and_draws(tmp_path) -> None:
    out = run_script("davs_geometry.py", "--out", str(tmp_path), "--steps", "25")
    assert "24 key-points" in out and "centroid O0:" in out and "theta1" in out
    walked = next(line for line in out.splitlines() if line.startswith("after "))
    assert "inside M': True" in walked  # 2-degree steps along u = 0 reach the DAVS
    png = tmp_path / "davs.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_evaluate_checkpoint_on_one_scene(tmp_path, monkeypatch, capsys) -> None:
    out = tmp_path / "eval.json"
    monkeypatch.setattr(sys, "argv", ["evaluate_checkpoint.py", "--episodes", "1",
                                      "--out", str(out)])
    runpy.run_path(str(EXAMPLES / "evaluate_checkpoint.py"), run_name="__main__")
    printed = capsys.readouterr().out
    assert "scene   0: success 1" in printed
    assert "1 of 1 scenes give the same success and length" in printed
    result = json.loads(out.read_text())
    assert result["meta"]["env_id"] == "CubeBagClean-v5"
    assert result["meta"]["train_env_id"] == "CubeBagClean-v3"
    committed = json.loads((RUN / "eval.json").read_text())["episodes"][0]
    got = result["episodes"][0]
    assert (got["success"], got["length"]) == (committed["success"], committed["length"])
    assert got["reward"] == pytest.approx(committed["reward"], abs=REWARD_TOL)


@pytest.mark.slow
def test_evaluate_checkpoint_reproduces_the_committed_evaluation(tmp_path) -> None:
    """A v3 checkpoint on CubeBagClean-v5, five scenes, in a fresh interpreter: the same
    episodes as its committed evaluation on CubeBagClean-v3."""
    out = tmp_path / "eval.json"
    printed = run_script("evaluate_checkpoint.py", "--episodes", "5", "--out", str(out),
                         timeout=900)
    assert "5 of 5 scenes give the same success and length" in printed
    committed = json.loads((RUN / "eval.json").read_text())["episodes"][:5]
    for got, want in zip(json.loads(out.read_text())["episodes"], committed, strict=True):
        assert (got["seed"], got["success"], got["length"]) == \
            (want["seed"], want["success"], want["length"])
        assert got["reward"] == pytest.approx(want["reward"], abs=REWARD_TOL)
