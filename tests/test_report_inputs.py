"""Tests of what ``davs report`` reads and writes when its files are not as expected.

A malformed evaluation JSON, run ``config.json`` or ``monitor.csv`` is one error line naming
the file (exit 2); an unparseable JSON is skipped with a warning. The report's folder holds
the whole old report or the whole new one. The evaluation JSONs it reads are written by
``davs evaluate --out`` atomically, with the replacement of an older one logged.
"""

from __future__ import annotations

import copy
import json
import logging
from pathlib import Path
from types import SimpleNamespace

import pytest

from davs.cli import main
from davs.experiments.monitor_csv import MONITOR_COLUMNS
from davs.experiments.report import build_report

ENV = "CubeBagClean-v3"


def _eval_doc(seed=0, successes=(True, False, True), method="ppo", omega=None):
    eps = [{"seed": i, "success": ok, "length": 20 if ok else 200,
            "reward": 100.0 if ok else 1.0, "discounted_return": 50.0, "sim_failure": None,
            "davs_fallback": 0} for i, ok in enumerate(successes)]
    n, k = len(eps), sum(successes)
    return {
        "meta": {"env_id": ENV, "camera_birth": "fixed", "ee_birth": "fixed",
                 "dynamics": "seen", "shape": "train", "method": method, "omega": omega,
                 "train_seed": seed, "train_env_id": ENV, "train_env": None, "env": None},
        "summary": {"episodes": n, "successes": k, "success_rate": k / n,
                    "success_rate_ci95": [0.1, 0.9], "mean_length": 80.0,
                    "mean_length_ci95": [10.0, 150.0], "mean_reward": 67.0,
                    "mean_reward_ci95": [None, None], "sim_failures": 0},
        "episodes": eps,
        "behaviour": {"camera_path_deg": {"mean": 12.0, "std": 1.0, "min": 11.0,
                                          "max": 13.0}},
    }


def _config(method="ppo", omega=None, seed=0, cam="fixed"):
    return {"env_id": ENV, "method": method, "omega": omega, "seed": seed,
            "total_steps": 1000,
            "env": {"camera_birth": cam, "ee_birth": "fixed", "dynamics": "seen",
                    "shape": "train"}}


def _monitor_text(n=30):
    rows = [",".join(MONITOR_COLUMNS)]
    rows += [f"{(i + 1) * 100},{i},0,{i}.0,{i}.5,100,{int(i > 10)},,0,{i}.0" for i in range(n)]
    return "\r\n".join(rows) + "\r\n"


def _runs(root: Path, doc=None, config=None, monitor=None, name="ppo_seed0") -> Path:
    """A runs tree with one run folder: ``eval.json``, ``config.json`` and ``monitor.csv``
    (a ``str`` is written as is, anything else as JSON)."""
    d = root / name
    d.mkdir(parents=True, exist_ok=True)
    for fname, x in (("eval.json", _eval_doc() if doc is None else doc),
                     ("config.json", _config() if config is None else config)):
        (d / fname).write_text(x if isinstance(x, str) else json.dumps(x))
    (d / "monitor.csv").write_text(_monitor_text() if monitor is None else monitor,
                                   newline="")
    return root


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _edit(path: str, value, delete: bool = False):
    """An evaluation whose field at ``path`` (dotted; ``episodes.0.success``) is
    ``value``, or deleted."""
    d = _eval_doc()
    *head, last = path.split(".")
    obj = d
    for k in head:
        obj = obj[int(k)] if isinstance(obj, list) else obj[k]
    if delete:
        del obj[last]
    else:
        obj[int(last) if isinstance(obj, list) else last] = value
    return d


# ---------------------------------------------------------------------------- malformed inputs
@pytest.mark.parametrize("doc,message", [
    (_edit("summary.success_rate", None, delete=True), "summary lacks 'success_rate'"),
    (_edit("summary.success_rate", None),
     "summary.success_rate must be a number in [0, 1], got null"),
    (_edit("summary.success_rate", "0.5"),
     'summary.success_rate must be a number in [0, 1], got "0.5"'),
    (_edit("summary.mean_reward", True), "summary.mean_reward must be a number, got true"),
    (_edit("summary.episodes", "ten"), 'summary.episodes must be an integer >= 0, got "ten"'),
    (_edit("summary.mean_length_ci95", ["a", 1]),
     'summary.mean_length_ci95 must be a [low, high] pair of numbers or null, got ["a", 1]'),
    (_edit("summary", [1]), "summary must be an object, got [1]"),
    (_edit("meta.train_seed", [0]), "meta.train_seed must be an integer or null, got [0]"),
    (_edit("meta.env_id", ["x"]), 'meta.env_id must be a string, got ["x"]'),
    (_edit("meta.method", None), "meta.method must be a string, got null"),
    (_edit("meta.omega", "half"), 'meta.omega must be a number or null, got "half"'),
    (_edit("meta.camera_birth", ["fixed"]),
     'meta.camera_birth must be a string or null, got ["fixed"]'),
    (_edit("meta.train_env", [1]), "meta.train_env must be an object or null, got [1]"),
    (_edit("meta.num_timesteps", "512"),
     'meta.num_timesteps must be an integer >= 0 or null, got "512"'),
    (_edit("meta.checkpoint", 7), "meta.checkpoint must be a string or null, got 7"),
    (_edit("meta.grid", "eval.json"), 'meta.grid must be an object or null, got "eval.json"'),
    (_edit("episodes.1.success", "yes"), 'episodes[1].success must be true or false, got "yes"'),
    (_edit("episodes.0.length", 2.5), "episodes[0].length must be an integer >= 0, got 2.5"),
    (_edit("episodes", {"0": 1}), 'episodes must be a list, got {"0": 1}'),
    (_edit("behaviour.camera_path_deg.mean", "x"),
     'behaviour.camera_path_deg must be an object with a "mean" number, or null, got '
     '{"mean": "x"'),
    (_edit("behaviour", 3), "behaviour must be an object, got 3"),
])
def test_a_malformed_eval_json_is_one_line_naming_the_file(tmp_path, capsys, doc, message):
    runs = _runs(tmp_path / "runs", doc=doc)
    bad = runs / "ppo_seed0" / "eval.json"
    with pytest.raises(ValueError) as exc:
        build_report(runs, tmp_path / "lib_out")
    assert str(exc.value).startswith(f"{bad}: {message}")
    assert main(["report", "--runs", str(runs), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err == f"davs report: error: {exc.value}\n"
    assert not (tmp_path / "out").exists()  # nothing written, not even the folder


@pytest.mark.parametrize("edit,message", [
    (lambda c: c.update(method=None), "config.method must be a string, got null"),
    (lambda c: c.pop("method"), "config lacks 'method'"),
    (lambda c: c.update(env_id=["x"]), 'config.env_id must be a string, got ["x"]'),
    (lambda c: c.update(seed="0"), 'config.seed must be an integer or null, got "0"'),
    (lambda c: c["env"].update(ee_birth=None), "env.ee_birth must be a string, got null"),
])
def test_a_malformed_run_config_is_one_line_naming_it(tmp_path, capsys, edit, message):
    cfg = _config()
    edit(cfg)
    runs = _runs(tmp_path / "runs", config=cfg)
    assert main(["report", "--runs", str(runs), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == (f"davs report: error: {runs / 'ppo_seed0' / 'config.json'}"
                                       f": {message}\n")


@pytest.mark.parametrize("monitor,message", [
    (_monitor_text(20).replace("\r\n1100,10,", '\r\n1100,10,"', 1),
     "line 12: unexpected end of data (an unbalanced quote?)"),
    (_monitor_text(10) + '1100,10,0,"1.0,x,100,0,,0,1\r\n' + _monitor_text(5000),
     "line 12: field larger than field limit (131072) (an unbalanced quote?)"),
    (_monitor_text(10).replace("\r\n500,4,0,4.0,", "\r\n500,4,0,four,", 1),
     "line 6: return 'four' is not a number"),
], ids=["stray-quote", "stray-quote-field-limit", "not-a-number"])
def test_a_malformed_monitor_is_one_line_naming_the_file_and_line(tmp_path, capsys, monitor,
                                                                  message):
    runs = _runs(tmp_path / "runs", monitor=monitor)
    assert main(["report", "--runs", str(runs), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err == (f"davs report: error: monitor CSV {runs / 'ppo_seed0' / 'monitor.csv'}, "
                   f"{message}\n")


# ---------------------------------------------------------------------------- skipped files
def test_an_unparseable_json_is_skipped_with_a_warning(tmp_path, caplog):
    runs = _runs(tmp_path / "runs")
    torn = runs / "ppo_seed1" / "eval.json"
    torn.parent.mkdir()
    torn.write_text(json.dumps(_eval_doc(seed=1))[:200])  # an evaluation cut short
    (runs / "notes.json").write_bytes(b"\xff\xfe not json")
    # JSONs that are not evaluations (a record, the report's own) pass without a word
    (runs / "ppo_seed0" / "record.json").write_text(json.dumps({"episode": {}, "method": "x",
                                                                "env_id": ENV}))
    (runs / "learning.json").write_text(json.dumps({"runs": []}))
    with caplog.at_level(logging.WARNING, logger="davs.experiments.report"):
        res = build_report(runs, tmp_path / "out")
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 2, warned
    assert any(str(torn) in m and "not readable JSON" in m for m in warned)
    assert any(str(runs / "notes.json") in m for m in warned)
    summary = json.loads(Path(res["summary"]).read_text())
    assert [a["train_seeds"] for a in summary] == [[0]]


def test_an_evaluation_without_episodes_is_skipped_with_a_warning(tmp_path, caplog):
    # what deploy writes when it halts before its first episode
    runs = _runs(tmp_path / "runs")
    halted = runs / "deploy.json"
    halted.write_text(json.dumps({"meta": {"env_id": ENV, "method": "ppo", "omega": None},
                                  "summary": {"episodes": 0}, "episodes": []}))
    with caplog.at_level(logging.WARNING, logger="davs.experiments.report"):
        res = build_report(runs, tmp_path / "out")
    assert f"skipped {halted}: it holds no episodes" in caplog.text
    assert len(json.loads(Path(res["summary"]).read_text())) == 1


def test_a_deploy_summary_is_not_pooled_with_the_sims_evaluations(tmp_path):
    """A deploy JSON (meta names the backend) beside a run used to form a cell of its own
    ("None camera, None EE") and to enter the pooled rows."""
    runs = _runs(tmp_path / "runs")
    doc = _eval_doc(successes=(True,) * 5)
    doc["meta"]["backend"] = "sim"
    (runs / "ppo_seed0" / "deploy_overhead.json").write_text(json.dumps(doc))
    res = build_report(runs, tmp_path / "out")
    summary = json.loads(Path(res["summary"]).read_text())
    assert len(summary) == 1 and summary[0]["episodes"] == 3
    assert "None camera" not in Path(res["runs"]).read_text()


def test_a_torn_last_monitor_line_is_not_an_error(tmp_path):
    # a run still training, or killed mid-write
    runs = _runs(tmp_path / "runs", monitor=_monitor_text(30) + "3100,30,0,1")
    res = build_report(runs, tmp_path / "out")
    learning = json.loads(Path(res["learning_json"]).read_text())
    assert learning["runs"][0]["episodes"] == 30


# ---------------------------------------------------------------------------- all old or all new
def _good_then(tmp_path, second_runs) -> tuple[Path, dict[str, bytes]]:
    """A whole report in ``out``, then ``build_report(second_runs, out)``, which must fail;
    returns ``out`` and its files before the second report."""
    first = _runs(tmp_path / "first")
    out = tmp_path / "out"
    build_report(first, out)
    before = _snapshot(out)
    assert {"tables.md", "summary.json", "runs.md", "learning.md", "learning.json",
            "behaviour.md"} < set(before) and any(n.startswith("curves_") for n in before)
    with pytest.raises(ValueError):
        build_report(second_runs, out)
    return out, before


def test_a_report_failing_on_a_late_input_leaves_the_old_report_whole(tmp_path):
    # Other evaluation numbers (every table would change), and a monitor the report reads
    # only after the tables are computed: before, tables.md, summary.json and runs.md were
    # already rewritten when it failed.
    doc = _eval_doc(successes=(True, True, True, True))
    second = _runs(tmp_path / "second", doc=doc,
                   monitor=_monitor_text(10).replace("\r\n500,4,0,4.0,", "\r\n500,4,0,x,", 1))
    out, before = _good_then(tmp_path, second)
    assert _snapshot(out) == before


def test_a_report_failing_while_it_writes_leaves_the_old_report_whole(tmp_path, monkeypatch,
                                                                      capsys):
    second = _runs(tmp_path / "second", doc=_eval_doc(successes=(True, True)))
    first = _runs(tmp_path / "first")
    out = tmp_path / "out"
    build_report(first, out)
    before = _snapshot(out)
    real = Path.write_bytes
    written = []

    def disk_full_on_the_third(self, data):
        written.append(self.name)
        if len(written) == 3:
            real(self, data[: len(data) // 2])
            raise OSError(28, "No space left on device", str(self))
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", disk_full_on_the_third)
    with pytest.raises(OSError, match="No space left"):
        build_report(second, out)
    monkeypatch.undo()
    assert _snapshot(out) == before  # no new file, no temporary file left
    # through the CLI: one line, exit 4 (an output that could not be written, not bad input)
    monkeypatch.setattr(Path, "write_bytes", disk_full_on_the_third)
    written.clear()
    capsys.readouterr()
    assert main(["report", "--runs", str(second), "--out", str(out)]) == 4
    monkeypatch.undo()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("davs report: error: could not write ")
    assert err[0].endswith(".tmp: No space left on device"), err
    assert _snapshot(out) == before


def test_a_new_report_replaces_every_file_and_drops_curves_it_no_longer_draws(tmp_path):
    runs = _runs(tmp_path / "runs")
    _runs(runs, config=_config(cam="random"), name="ppo_randcam")
    out = tmp_path / "out"
    build_report(runs, out)
    curves = sorted(p.name for p in out.glob("curves_*.png"))
    assert len(curves) == 2
    (out / "mine.txt").write_text("not the report's")
    second = _runs(tmp_path / "second", doc=_eval_doc(successes=(True, True)))
    res = build_report(second, out)
    now = sorted(p.name for p in out.glob("curves_*.png"))
    assert len(now) == 1 and now[0] in curves
    assert (out / "mine.txt").exists() and not list(out.glob("*.tmp"))
    assert set(res) >= {"tables", "summary", "runs", "learning", "learning_json", "behaviour",
                        "curves0"} and all(Path(p).exists() for p in res.values())
    assert json.loads((out / "summary.json").read_text())[0]["success_rate"] == 1.0


# ---------------------------------------------------------------------------- evaluate --out
def _fake_agent(monkeypatch, episodes_json_breaker=False):
    """Let :func:`davs.experiments.evaluate.evaluate` run without an env: a scripted agent
    whose episodes are made up."""
    import davs.experiments.evaluate as ev
    from davs.envs.config import CubeBagConfig

    cfg = CubeBagConfig.for_env(ENV)
    agent = SimpleNamespace(name="oracle", env_id=ENV, env_config=cfg, omega=None,
                            checkpoint=None,
                            make_env=lambda: SimpleNamespace(close=lambda: None))
    monkeypatch.setattr(ev, "load_agent", lambda *a, **k: agent)

    def episode(agent, env, seed, on_step=None):
        # an object json cannot write: the dump fails half-way through the file
        fail = object() if episodes_json_breaker else None
        return ev.EvalEpisode(seed, True, 20, 100.0, 50.0, fail, 0)

    monkeypatch.setattr(ev, "run_episode", episode)
    return ev


def test_evaluate_out_replaces_an_evaluation_atomically_and_says_so(tmp_path, monkeypatch,
                                                                    caplog, capsys):
    ev = _fake_agent(monkeypatch)
    out = tmp_path / "eval.json"
    old = _eval_doc(successes=(True,) * 100)
    out.write_text(json.dumps(old))
    with caplog.at_level(logging.INFO, logger="davs.experiments.evaluate"):
        assert main(["evaluate", "--policy", "oracle", "--episodes", "1", "--out",
                     str(out)]) == 0
    rec = [r for r in caplog.records if "replaced" in r.getMessage()]
    assert len(rec) == 1 and rec[0].levelno == logging.WARNING
    assert rec[0].getMessage() == (f"replaced {out}, which held 100 episode(s), by this "
                                   f"evaluation of 1")
    assert f"wrote {out}" in capsys.readouterr().out
    assert json.loads(out.read_text())["summary"]["episodes"] == 1
    assert not list(tmp_path.glob("*.tmp"))
    # a longer evaluation over a shorter one: INFO only
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="davs.experiments.evaluate"):
        ev.evaluate(policy="oracle", episodes=3, out=out)
    rec = [r for r in caplog.records if "replaced" in r.getMessage()]
    assert len(rec) == 1 and rec[0].levelno == logging.INFO
    assert rec[0].getMessage().endswith("which held 1 episode(s), by this evaluation of 3")
    # a file that is not an evaluation is replaced too, with a warning
    out.write_text("notes")
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="davs.experiments.evaluate"):
        ev.evaluate(policy="oracle", episodes=1, out=out)
    assert "which was not an evaluation JSON" in caplog.text


def test_evaluate_out_failing_mid_write_keeps_the_old_file(tmp_path, monkeypatch):
    ev = _fake_agent(monkeypatch, episodes_json_breaker=True)
    out = tmp_path / "eval.json"
    old = json.dumps(_eval_doc(successes=(True,) * 100))
    out.write_text(old)
    with pytest.raises(TypeError, match="not JSON serializable"):
        ev.evaluate(policy="oracle", episodes=2, out=out)
    assert out.read_text() == old and not list(tmp_path.glob("*.tmp"))


def test_the_eval_doc_of_these_tests_is_a_valid_evaluation(tmp_path):
    # guards the fixtures above: every malformed case differs from a good file by one field
    runs = _runs(tmp_path / "runs", doc=copy.deepcopy(_eval_doc()))
    res = build_report(runs, tmp_path / "out")
    md = Path(res["runs"]).read_text()
    assert "| ppo (w/o DAVS) | 0 | ppo_seed0 | – | 3 |" in md
    assert "| ppo (w/o DAVS) | 0 | – | 2/3 | – → – | –, – | –, – | 12.0 | – |" in \
        Path(res["behaviour"]).read_text()
