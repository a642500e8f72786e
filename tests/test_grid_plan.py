"""Experiment plans (davs.experiments.plan): the shipped plans, merging, and one-line errors."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from davs.env_specs import ENV_IDS
from davs.experiments.plan import PlanError, load_plan, parse_plan

PLANS = Path(__file__).resolve().parents[1] / "plans"
# the one cell of plans/paper.toml whose extension rule fired (docs/experiments.md): 100 k
EXTENDED_CELL = "obst_randcam_randee/"


def base_plan() -> dict:
    return {
        "grid": {"retries": 1},
        "defaults": {"env": "CubeBagClean-v2", "steps": 500, "seeds": [0, 1],
                     "ppo": {"n_steps": 64}, "env_options": {"image_size": 36},
                     "evaluations": ["seen"]},
        "evaluations": {"seen": {"file": "eval.json", "episodes": 5},
                        "newdyn": {"dynamics": "new", "deferred": True}},
        "cell": [{"name": "c", "camera_birth": "random",
                  "methods": ["ppo", {"method": "davs", "omega": 0.5}]}],
    }


def test_paper_plan_is_tables_1_and_2_on_the_newest_task():
    plan = load_plan(PLANS / "paper.toml")
    assert len(plan.runs) == 42 and plan.n_evaluations == 90 and plan.retries == 2
    assert {r.config.env_id for r in plan.runs} == set(ENV_IDS)
    assert all(r.config.n_envs == 2 for r in plan.runs)
    # 50 k a run, but for the one cell whose extension rule fired (docs/experiments.md):
    # all 10 runs of CubeBagObst random/random, the pilot's included, go on to 100 k
    steps = {r.key: r.config.total_steps for r in plan.runs}
    extended = {k for k, n in steps.items() if k.startswith(EXTENDED_CELL)}
    assert len(extended) == 10 and all(steps[k] == 100_000 for k in extended)
    assert all(n == 50_000 for k, n in steps.items() if k not in extended)
    # 1. Table 1's four CubeBagClean cells come first: their 24 runs (ppo and davs, 3 seeds)
    # get seen, new-dynamics and unseen-shape evaluations, none deferred, so that each
    # run's three evaluations follow its training.
    t1 = plan.runs[:24]
    assert [r.cell for r in t1[::6]] == ["clean_fixcam_fixee", "clean_randcam_fixee",
                                         "clean_fixcam_randee", "clean_randcam_randee"]
    assert {(r.config.method, r.config.omega) for r in t1} == {("ppo", None), ("davs", 1.0)}
    assert {r.config.seed for r in t1} == {0, 1, 2}
    for r in t1:
        assert [(e.file, e.deferred, dict(e.overrides)) for e in r.evaluations] == [
            ("eval.json", False, {}), ("eval_newdyn.json", False, {"dynamics": "new"}),
            ("eval_unseen.json", False, {"shape": "unseen"})]
        assert (r.config.env.dynamics, r.config.env.shape) == ("seen", "train")
    assert all([e.file for e in r.evaluations] == ["eval.json"] for r in plan.runs[24:])
    # the order of the file: cell by cell, method by method, seed by seed
    assert [r.key for r in plan.runs[:4]] == [
        "clean_fixcam_fixee/ppo_seed0", "clean_fixcam_fixee/ppo_seed1",
        "clean_fixcam_fixee/ppo_seed2", "clean_fixcam_fixee/davs_seed0"]
    births = {(r.cell, r.config.env.camera_birth, r.config.env.ee_birth) for r in plan.runs}
    assert ("clean_randcam_fixee", "random", "fixed") in births
    assert ("clean_fixcam_randee", "fixed", "random") in births
    # 2.-4. Table 2 (seeds 0-1): Clean's other rows, then the Obst pilot, then the rest.
    keys = [r.key for r in plan.runs[24:]]
    assert keys[:6] == [f"clean_randcam_randee/{n}_seed{k}"
                        for n in ("davs_w0", "davs_w0.5", "vs") for k in (0, 1)]
    assert keys[6:8] == ["obst_randcam_randee/ppo_seed0", "obst_randcam_randee/davs_seed0"]
    t2 = {(r.config.env.obstacle, r.name, r.config.seed) for r in plan.runs
          if (r.config.env.camera_birth, r.config.env.ee_birth) == ("random", "random")}
    names = {"ppo", "davs", "davs_w0", "davs_w0.5", "vs"}
    assert {(o, n, k) for o in (False, True) for n in names for k in (0, 1)} <= t2
    assert {x for x in t2 if x[2] == 2} == {(False, "ppo", 2), (False, "davs", 2)}
    omegas = {r.name: r.config.omega for r in plan.runs if r.config.method == "davs"}
    assert omegas == {"davs": 1.0, "davs_w0": 0.0, "davs_w0.5": 0.5}
    static = [r for r in plan.runs if r.config.method == "static"]
    assert [r.key for r in static] == ["obst_fixcam_randee/static_seed0",
                                       "obst_fixcam_randee/static_seed1"]
    assert all(r.config.env.obstacle for r in static)
    assert len({r.rel_dir for r in plan.runs}) == 42


def test_davs_train_defaults_to_the_paper_plans_budget(capsys):
    """One run of ``davs train`` without --steps is one run of the paper plan, and the CLI
    takes that default from TrainConfig (its --steps default is None: no copy)."""
    from davs.cli import build_parser
    from davs.cli.rl_cmds import _new_config
    from davs.experiments.config import TrainConfig

    # the plan's budget; the one extended cell (100 k, by the plan's rule) is not the default
    budgets = {r.config.total_steps for r in load_plan(PLANS / "paper.toml").runs
               if not r.key.startswith(EXTENDED_CELL)}
    assert budgets == {TrainConfig().total_steps} == {50_000}
    parser = build_parser()
    args = parser.parse_args(["train", "--out", "runs/x"])
    assert args.steps is None and _new_config(args).total_steps == 50_000
    assert _new_config(parser.parse_args(["train", "--steps", "7", "--out", "x"])).total_steps == 7
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "--help"])
    assert "(default 50000;" in " ".join(capsys.readouterr().out.split())


def test_smoke_plan_is_two_tiny_runs():
    plan = load_plan(PLANS / "smoke.toml")
    assert [r.key for r in plan.runs] == ["smoke/ppo_seed0", "smoke/davs_seed0"]
    for r in plan.runs:
        assert r.config.n_envs == 1 and r.config.total_steps <= 1024
        assert [(e.file, e.episodes) for e in r.evaluations] == [("eval.json", 2)]
        assert r.config.env.image_size == 36 and r.config.ppo.n_steps == 64


@pytest.mark.parametrize("path", sorted(PLANS.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_plan_loads(path):
    plan = load_plan(path)
    assert plan.runs and plan.description


def test_settings_merge_defaults_then_cell_then_method():
    d = base_plan()
    d["cell"][0]["ppo"] = {"batch_size": 32}
    d["cell"][0]["steps"] = 700
    d["cell"][0]["methods"][1]["steps"] = 900
    d["cell"][0]["methods"][1]["seeds"] = [3]
    d["cell"][0]["methods"][1]["evaluations"] = ["seen", "newdyn"]
    plan = parse_plan(d, "p.toml")
    assert plan.path == "p.toml" and plan.retries == 1
    assert [r.key for r in plan.runs] == ["c/ppo_seed0", "c/ppo_seed1", "c/davs_w0.5_seed3"]
    ppo0, _, davs = plan.runs
    assert (ppo0.config.ppo.n_steps, ppo0.config.ppo.batch_size) == (64, 32)
    assert (ppo0.config.total_steps, davs.config.total_steps) == (700, 900)
    assert davs.config.omega == 0.5 and davs.config.seed == 3 and ppo0.config.omega is None
    assert ppo0.config.env.camera_birth == "random" and ppo0.config.env.ee_birth == "fixed"
    assert ppo0.config.env.image_size == 36
    assert [e.name for e in ppo0.evaluations] == ["seen"]
    assert [e.name for e in davs.evaluations] == ["seen", "newdyn"]
    assert davs.evaluations[1].file == "eval_newdyn.json" and davs.evaluations[1].episodes == 100


def _set(d: dict, path: str, value) -> dict:
    d = copy.deepcopy(d)
    *head, last = path.split(".")
    node = d
    for k in head:
        node = node[int(k)] if isinstance(node, list) else node[k]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return d


@pytest.mark.parametrize("path,value,needle", [
    ("cells", [], "unknown key 'cells'"),
    ("grid.retry", 3, "[grid]: unknown key 'retry'"),
    ("defaults.stepz", 3, "[defaults]: unknown key 'stepz'"),
    ("cell.0.omega", 1.0, "cell 'c': unknown key 'omega'"),
    ("cell.0.methods.1.omgea", 1.0, "cell 'c', method 'davs': unknown key 'omgea'"),
    ("evaluations.seen.episode", 3, "[evaluations.seen]: unknown key 'episode'"),
    ("cell.0.methods.0", "ppo2", "unknown method 'ppo2'"),
    ("cell.0.methods.1.method", "DAVS", "unknown method 'DAVS'"),
    ("cell.0.env", "CubeBagFoo-v1", "unknown env id 'CubeBagFoo-v1'"),
    ("defaults.evaluations", ["seen", "unseen"], "unknown evaluation 'unseen'"),
    ("defaults.steps", 0, "steps must be an integer >= 1, got 0"),
    ("defaults.steps", 1.5e4, "steps must be an integer >= 1, got 15000.0"),
    ("defaults.steps", "100", "steps must be an integer >= 1, got '100'"),
    ("defaults.seeds", [-1], "a seed must be an integer >= 0, got -1"),
    ("defaults.seeds", [0, 0], "a seed is listed twice"),
    ("defaults.seeds", 0, "seeds must be a non-empty list"),
    ("defaults.n_envs", 0, "n_envs must be an integer >= 1, got 0"),
    ("defaults.checkpoint_minutes", -1, "checkpoint_minutes must be a positive number"),
    ("grid.retries", -1, "[grid] retries must be an integer >= 0, got -1"),
    ("evaluations.seen.episodes", 0, "[evaluations.seen] episodes must be an integer >= 1"),
    ("evaluations.seen.seed_start", -2, "seed_start must be an integer >= 0, got -2"),
    ("evaluations.seen.dynamics", "old", "dynamics='old' is not allowed"),
    ("evaluations.seen.file", "results.json", "file must be a file name eval*.json"),
    ("evaluations.newdyn.file", "eval.json", "two evaluations write eval.json"),
    ("cell.0.methods.1.omega", 1.5, "omega must be in [0, 1], got 1.5"),
    ("cell.0.methods.0", {"method": "ppo", "omega": 0.5}, "omega is for davs only"),
    ("cell.0.camera_birth", "sometimes", "camera_birth='sometimes' is not allowed"),
    ("defaults.ppo", {"n_steps": 0}, "n_steps must be a positive int, got 0"),
    ("defaults.ppo", {"n_step": 64}, "unknown PPOConfig options: ['n_step']"),
    ("defaults.env_options", {"image_size": 10}, "image_size must be an int in [36, 512]"),
    ("defaults.env_options", {"camera_birth": "random"}, "may not set 'camera_birth'"),
    ("cell.0.name", "a/b", "name must be a folder name"),
    ("cell.0.methods", [], "methods must be a non-empty list"),
    ("cell.0.methods.1", {"method": "ppo"}, "two runs write to c/ppo_seed0"),
    # values the configs read wrongly or that failed only inside every trial
    ("defaults.ppo", {"net_arch": "64"}, "net_arch must be a list of ints in [1, 65_536] "
                                         "(the hidden layers' widths), got '64'"),
    ("defaults.ppo", {"net_arch": [float("inf")]}, "net_arch must be a list of ints"),
    ("defaults.ppo", {"net_arch": [10**40]}, "net_arch must be a list of ints"),
    ("defaults.ppo", {"norm_obs": "yes"}, "norm_obs must be true or false, got 'yes'"),
    ("defaults.ppo", {"norm_reward": 1}, "norm_reward must be true or false, got 1"),
    ("defaults.ppo", {"log_std_init": float("nan")}, "log_std_init must be a number in "
                                                     "[-40, 40]"),
    ("defaults.ppo", {"learning_rate": True}, "learning_rate must be a positive finite "
                                              "number, got True"),
    ("cell.0.methods.1.omega", "0.5", "method 'davs': omega must be a number in [0, 1], "
                                      "got '0.5'"),
    ("defaults.env_options", {"bag_mesh": "/nonexistent/tote.obj"},
     "cell 'c', method 'ppo': env_options bag_mesh '/nonexistent/tote.obj' does not exist"),
    ("evaluations.seen.bag_mesh", "/nonexistent/tote.obj",
     "[evaluations.seen] bag_mesh '/nonexistent/tote.obj' does not exist"),
    ("evaluations.seen.bag_mesh", "", "[evaluations.seen] bag_mesh must be a path"),
    ("defaults.env_options", {"fov_deg": 1e-7}, "fov_deg must be a number in [1, 170) deg"),
    ("defaults.env_options", {"max_steps": True}, "max_steps must be an int in [1, 2**53]"),
])
def test_bad_plans_are_one_line_errors(path, value, needle):
    with pytest.raises(PlanError) as info:
        parse_plan(_set(base_plan(), path, value), "p.toml")
    msg = str(info.value)
    assert needle in msg and msg.startswith("plan p.toml: ") and "\n" not in msg


def test_a_run_setting_table_that_is_not_a_table_is_one_line():
    # An earlier table's ppo that is not a table left nothing to merge a later one into.
    for path, value, later, needle in (
        ("defaults.ppo", 5, ("cell", 0, "ppo", {"n_steps": 64}),
         "[defaults]: ppo must be a table, got int 5"),
        ("cell.0.env_options", "x", ("method", 1, "env_options", {"image_size": 36}),
         "cell 'c': env_options must be a table, got str 'x'"),
        ("cell.0.methods.1.ppo", [64], None, "method 'davs_w0.5': ppo must be a table, got list"),
    ):
        d = _set(base_plan(), path, value)
        if later is not None:
            kind, i, key, table = later
            node = d["cell"][i] if kind == "cell" else d["cell"][0]["methods"][i]
            node[key] = table
        with pytest.raises(PlanError) as info:
            parse_plan(d, "p.toml")
        msg = str(info.value)
        assert needle in msg and msg.startswith("plan p.toml: ") and "\n" not in msg


def test_an_existing_bag_mesh_passes_the_plan_check(tmp_path):
    mesh = tmp_path / "tote.obj"
    mesh.write_text("v 0 0 0\n")  # only its existence is checked here; the env loads it
    d = _set(base_plan(), "defaults.env_options", {"image_size": 36, "bag_mesh": str(mesh)})
    d["evaluations"]["seen"]["bag_mesh"] = str(mesh)
    plan = parse_plan(d)
    assert {r.config.env.bag_mesh for r in plan.runs} == {str(mesh)}
    assert dict(plan.runs[0].evaluations[0].overrides) == {"bag_mesh": str(mesh)}
    with pytest.raises(PlanError, match=f"bag_mesh '{tmp_path}' is a folder, not a mesh file"):
        parse_plan(_set(base_plan(), "evaluations.seen.bag_mesh", str(tmp_path)))


def test_any_error_building_a_config_is_one_plan_error_line(monkeypatch):
    from davs.experiments import plan as plan_module

    def overflow(d):
        raise OverflowError("cannot convert float infinity to integer")

    monkeypatch.setattr(plan_module.PPOConfig, "from_dict", overflow)
    with pytest.raises(PlanError) as info:
        parse_plan(base_plan(), "p.toml")
    assert str(info.value) == ("plan p.toml: cell 'c', method 'ppo': cannot convert float "
                               "infinity to integer")


def test_a_step_budget_is_bounded_at_a_billion(tmp_path):
    # TOML reads 10^20 written out as an integer (1e20 is a float, refused as such)
    with pytest.raises(PlanError, match="steps must be at most 1_000_000_000, got "
                                        "100_000_000_000_000_000_000"):
        parse_plan(_set(base_plan(), "defaults.steps", 10**20), "p.toml")
    plan = parse_plan(_set(base_plan(), "defaults.steps", 10**9))
    assert {r.config.total_steps for r in plan.runs} == {10**9}
    f = tmp_path / "big.toml"
    f.write_text((PLANS / "smoke.toml").read_text().replace(
        "steps = 512", "steps = 100_000_000_000_000_000_000"))
    with pytest.raises(PlanError, match="at most 1_000_000_000"):
        load_plan(f)


@pytest.mark.parametrize("path,value,needle", [
    ("defaults.seeds", [18446744073709551616],
     "a seed must be at most 4_294_967_295, got 18_446_744_073_709_551_616"),
    ("defaults.seeds", [2**32], "a seed must be at most 4_294_967_295"),
    ("defaults.n_envs", 100000, "n_envs must be at most 64, got 100_000"),
    ("evaluations.seen.episodes", 1000000000000000000,
     "[evaluations.seen] episodes must be at most 100_000"),
])
def test_seeds_workers_and_evaluation_episodes_are_range_checked(path, value, needle):
    with pytest.raises(PlanError) as exc:
        parse_plan(_set(base_plan(), path, value))
    assert needle in str(exc.value) and "\n" not in str(exc.value)
    # the bounds themselves are allowed
    ok = {"defaults.seeds": [2**32 - 1], "defaults.n_envs": 64,
          "evaluations.seen.episodes": 100_000}[path]
    parse_plan(_set(base_plan(), path, ok))


def test_a_plan_needs_a_cell_and_an_env():
    d = base_plan()
    del d["cell"]
    with pytest.raises(PlanError, match="no \\[\\[cell\\]\\]"):
        parse_plan(d)
    d = base_plan()
    del d["defaults"]["env"]
    with pytest.raises(PlanError, match="cell 'c': no env"):
        parse_plan(d)
    d = base_plan()
    d["cell"].append(copy.deepcopy(d["cell"][0]))
    with pytest.raises(PlanError, match="two runs write to c/"):
        parse_plan(d)


def test_a_cell_split_in_two_keeps_its_task_and_the_plans_order():
    d = base_plan()
    first = d["cell"][0]
    other = {"name": "o", "camera_birth": "random", "ee_birth": "random",
             "methods": ["ppo"]}
    second = copy.deepcopy(first)
    second["methods"] = [{"method": "davs", "omega": 0.0}]
    d["cell"] = [first, other, second]
    plan = parse_plan(d)
    cells = [r.cell for r in plan.runs]
    # c's second part runs after o, as the plan orders it
    assert cells.index("o") < max(i for i, c in enumerate(cells) if c == "c")
    assert {r.name for r in plan.runs if r.cell == "c"} >= {"davs_w0"}
    bad = copy.deepcopy(second)
    bad["ee_birth"] = "random" if first.get("ee_birth") != "random" else "fixed"
    d["cell"] = [first, bad]
    with pytest.raises(PlanError, match="cell 'c' appears twice with another env or births"):
        parse_plan(d)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(PlanError, match="cannot read it"):
        load_plan(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\nretries = = 2\n")
    with pytest.raises(PlanError) as info:
        load_plan(bad)
    assert "not valid TOML" in str(info.value) and "line 2" in str(info.value)
    assert "\n" not in str(info.value)
    with pytest.raises(PlanError, match="cannot read it"):
        load_plan(tmp_path)  # a folder


# ------------------------------------------------------------------------ --only
def test_only_selects_runs_and_their_evaluations_by_key_prefix_in_the_plans_order():
    plan = load_plan(PLANS / "paper.toml")
    cell = plan.select(["clean_fixcam_fixee"])
    assert [r.key for r in cell.runs] == [f"clean_fixcam_fixee/{m}_seed{k}"
                                          for m in ("ppo", "davs") for k in (0, 1, 2)]
    assert cell.n_evaluations == 18 and cell.only == ("clean_fixcam_fixee",)
    assert cell.runs == plan.runs[:6]  # the same runs, evaluations and all
    one = plan.select(["obst_randcam_randee/ppo_seed0"])
    assert [r.key for r in one.runs] == ["obst_randcam_randee/ppo_seed0"]
    assert [e.file for e in one.runs[0].evaluations] == ["eval.json"]
    # repeatable: the plan's order, not the KEYs', and a run selected twice counts once
    two = plan.select(["obst_randcam_randee/ppo_seed0", "clean_fixcam_fixee/davs_seed2",
                       "clean_fixcam_fixee/davs"])
    assert [r.key for r in two.runs] == [
        "clean_fixcam_fixee/davs_seed0", "clean_fixcam_fixee/davs_seed1",
        "clean_fixcam_fixee/davs_seed2", "obst_randcam_randee/ppo_seed0"]
    # a prefix is a prefix of the key's text: davs_w0 is also davs_w0.5
    names = {r.name for r in plan.select(["clean_randcam_randee/davs_w0"]).runs}
    assert names == {"davs_w0", "davs_w0.5"}
    names = {r.name for r in plan.select(["clean_randcam_randee/davs_w0_"]).runs}
    assert names == {"davs_w0"}
    assert {r.cell for r in plan.select(["obst"]).runs} == {"obst_randcam_randee",
                                                           "obst_fixcam_randee"}
    assert len(plan.select(["obst"]).runs) == 42 - 30


def test_a_whole_run_key_selects_that_run_only():
    d = _set(base_plan(), "defaults.seeds", [1, 10, 11])
    plan = parse_plan(d, "p.toml")
    assert [r.key for r in plan.select(["c/ppo_seed1"]).runs] == ["c/ppo_seed1"]
    assert [r.key for r in plan.select(["c/ppo_seed1", "c/ppo_seed11"]).runs] == [
        "c/ppo_seed1", "c/ppo_seed11"]
    assert [r.key for r in plan.select(["c/ppo_seed"]).runs] == [
        "c/ppo_seed1", "c/ppo_seed10", "c/ppo_seed11"]


@pytest.mark.parametrize("key,needle", [
    ("nope", "'nope' matches no run of plan p.toml; its cells: c, o"),
    ("c/ppo_seed7", "'c/ppo_seed7' matches no run of plan p.toml; cell c's runs: ppo_seed0, "
                    "ppo_seed1, davs_w0.5_seed0, davs_w0.5_seed1"),
    ("C", "'C' matches no run of plan p.toml; its cells: c, o"),  # case counts
    ("", "an empty KEY; give a cell, a run key <cell>/<run>_seed<k> or a prefix of one"),
])
def test_a_key_that_selects_no_run_is_one_line_naming_it(key, needle):
    d = base_plan()
    d["cell"].append({"name": "o", "methods": ["vs"]})
    plan = parse_plan(d, "p.toml")
    with pytest.raises(PlanError) as info:
        plan.select(["c", key])  # one good KEY does not excuse a bad one
    assert str(info.value) == needle


def test_select_keys_of_no_runs():
    from davs.experiments.plan import select_keys

    with pytest.raises(PlanError, match="^'x' matches no run of folder f; it has no runs$"):
        select_keys([], ["x"], "folder f")
    assert select_keys(["a/b_seed0", "a/c_seed0"], ["a/c"], "f") == [1]
