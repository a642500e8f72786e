"""The probe's property selection (issue 29): names, what they pull in, None for the rest."""

import json

import pytest

from davs.probe import PROPERTIES, T6_CELLS, ProbeResult, probe_task, resolve_properties


def test_names_and_what_they_pull_in():
    assert resolve_properties(None) == PROPERTIES
    assert resolve_properties("t6,l5") == ("t6", "l5")
    assert resolve_properties(["L5", " t6 "]) == ("t6", "l5")
    assert resolve_properties("l1") == ("t1", "l1")  # measured on the same resets
    assert resolve_properties("l2") == ("t5", "l2")
    assert resolve_properties("l4") == ("t1", "t5", "l1", "l2", "l4")
    for bad in ("t7", "t1,x", "", ","):
        with pytest.raises(ValueError):
            resolve_properties(bad)


def test_t6_cells_are_the_grids_names():
    assert set(T6_CELLS) == {"fixcam_fixee", "randcam_fixee", "fixcam_randee",
                             "randcam_randee"}
    assert T6_CELLS["randcam_fixee"] == ("random", "fixed")
    fields = ProbeResult.__dataclass_fields__
    assert {"t6_blind_replay_success_by_cell", "l5_max_corner_drop", "l5_worst_corner",
            "properties"} <= set(fields)


def test_cli_rejects_an_unknown_property_in_one_line(capsys):
    from davs.cli import main

    assert main(["probe-task", "--properties", "t1,t9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown properties t9" in err[0]


def test_one_property_leaves_the_others_none():
    """T1 and L1 alone on one scene with a 2 x 2 grid: their keys measured, every other
    property's None, and the CLI's printing copes."""
    r = probe_task("CubeBagClean-v4", episodes=1, properties=["l1"], grid_shape=(2, 2))
    s = r.summary()
    assert r.properties == ["t1", "l1"]
    assert s["t1_max_cube_over_threshold"] is not None
    assert s["l1_birth_ring_over_threshold"] is not None
    skipped = [k for k in s if k.startswith(("t2", "t3", "t4", "t5", "t6", "l2", "l3", "l4",
                                             "l5"))]
    assert skipped and all(s[k] is None for k in skipped)
    assert [p[0] for p in r.per_scene["phase_seconds"]] == ["T1, L1"]
    assert set(r.per_scene) == {"t1_max_cube_pixels", "l1_birth_ring_fraction",
                                "l1_max_ring_fraction_at_rest", "l4_rest_phi",
                                "phase_seconds"}
    json.dumps(s)  # None is JSON null


@pytest.mark.slow
def test_t6_by_cell_on_its_recording_scene():
    """T6 alone on scene 0, the recording's own scene: the replay with fixed births repeats
    the oracle's success, every cell is reported, and the v1 key is the random/random cell."""
    r = probe_task("CubeBagClean-v4", episodes=1, properties="t6", grid_shape=(2, 2))
    cells = r.t6_blind_replay_success_by_cell
    assert list(cells) == ["fixcam_fixee", "randcam_fixee", "fixcam_randee", "randcam_randee"]
    assert cells["fixcam_fixee"] == 1.0
    assert r.t6_blind_replay_success == cells["randcam_randee"]
    assert r.properties == ["t6"] and r.t1_max_cube_over_threshold is None
    assert all(len(r.per_scene[f"t6_{c}_success"]) == 1 for c in cells)
