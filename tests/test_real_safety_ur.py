"""The ur backend against the in-process fake of ur-rtde, and the safety layer's clamps."""

import math
import os
import signal
import socket
import threading
import time

import numpy as np
import pytest

from davs.real import ur
from davs.real.config import load_config
from davs.real.fake_ur import (
    EMERGENCY_STOP_BITS,
    PROTECTIVE_STOP_BITS,
    FakeController,
    FakeRTDEControlInterface,
    FakeRTDEReceiveInterface,
    fake_modules,
)
from davs.real.interfaces import SafetyStatus
from davs.real.safety import Interrupted, SafetyLayer, SafetyStop, segment_box_entry
from davs.real.transforms import (
    invert,
    perceiver_tcp_pose,
    ur_pose_from_matrix,
)

CFG = load_config()
P_HOST, A_HOST = CFG.perceiver.host, CFG.actor.host
BIRTH = (math.radians(-35.0), math.radians(60.0))


def _birth_pose():
    return perceiver_tcp_pose(*BIRTH, np.asarray(CFG.centre_world_m), CFG.radius_m,
                              CFG.perceiver.T_world_base.matrix())


def _actor_rest_pose():
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])
    t[:3, 3] = CFG.actor.rest_world_m
    return invert(CFG.actor.T_world_base.matrix()) @ t


@pytest.fixture
def rig():
    pc = FakeController(P_HOST, tcp_pose=ur_pose_from_matrix(_birth_pose()))
    ac = FakeController(A_HOST, tcp_pose=ur_pose_from_matrix(_actor_rest_pose()))
    mods = fake_modules(pc, ac)
    p, a = ur.connect_arms(CFG, mods)
    layer = SafetyLayer(CFG, p, a)
    yield pc, ac, p, a, layer
    p.close()
    a.close()


def test_connect_sets_tcp_offset_and_watchdog(rig):
    pc, ac, *_ = rig
    assert pc.names()[:4] == ["RTDEControlInterface", "RTDEReceiveInterface", "setTcp",
                              "setWatchdog"]
    np.testing.assert_allclose(pc.tcp_offset, ur_pose_from_matrix(
        CFG.perceiver.tcp_offset.matrix()), atol=1e-12)
    np.testing.assert_allclose(ac.tcp_offset, ur_pose_from_matrix(
        CFG.actor.tcp_offset.matrix()), atol=1e-12)
    assert pc.watchdog_hz == ac.watchdog_hz == CFG.rtde.watchdog_min_hz


def test_pitch_yaw_move_sends_the_sphere_pose(rig):
    pc, ac, p, a, layer = rig
    target = (BIRTH[0] - math.radians(4.0), BIRTH[1] + math.radians(3.0))
    cmd = layer.perceiver_command(p.tcp_pose(), BIRTH, target)
    assert cmd.events == []
    pc.calls.clear()
    layer.execute(cmd, None)
    moves = [c for c in pc.calls if c[0] == "moveL"]
    assert len(moves) == 1
    pose, speed, acc, asynchronous = moves[0][1]
    want = ur_pose_from_matrix(perceiver_tcp_pose(*target, np.asarray(CFG.centre_world_m),
                                                  CFG.radius_m,
                                                  CFG.perceiver.T_world_base.matrix()))
    np.testing.assert_allclose(pose, want, atol=1e-12)
    assert (speed, acc, asynchronous) == (CFG.perceiver.speed_mps,
                                          CFG.perceiver.acceleration_mps2, True)
    names = pc.names()
    # While the move runs: progress polls, watchdog kicks and safety bits, until done.
    assert names.index("getSafetyStatusBits") < names.index("moveL")  # checked first
    after = names[names.index("moveL") + 1:]
    assert after.count("getAsyncOperationProgress") == pc.busy_polls + 1
    assert after.count("kickWatchdog") >= pc.busy_polls
    assert "getSafetyStatusBits" in after
    assert not [c for c in ac.calls if c[0] == "moveL"]  # the actor had nothing to do


def test_reachability_is_asked_before_the_move(rig):
    pc, _, p, _, layer = rig
    pc.calls.clear()
    layer.perceiver_command(p.tcp_pose(), BIRTH, (BIRTH[0], BIRTH[1] + 0.02))
    assert "getInverseKinematicsHasSolution" in pc.names()
    assert "isPoseWithinSafetyLimits" in pc.names()
    pc.reach_m = 0.2  # now nothing is reachable
    cmd = layer.perceiver_command(p.tcp_pose(), BIRTH, (BIRTH[0], BIRTH[1] + 0.02))
    assert cmd.pose is None and "not reachable" in cmd.events[-1]


def test_pitch_and_yaw_are_clamped(rig):
    _, _, p, _, layer = rig
    cmd = layer.perceiver_command(p.tcp_pose(), BIRTH, (math.radians(-20.0), BIRTH[1]),
                                  limit_step=False)
    assert cmd.pitch_yaw_rad[0] == pytest.approx(math.radians(-30.0))
    assert "pitch -20.0 clamped to -30.0" in cmd.events[0]
    cmd = layer.perceiver_command(p.tcp_pose(), BIRTH, (BIRTH[0], math.radians(40.0)),
                                  limit_step=False)
    assert cmd.pitch_yaw_rad[1] == pytest.approx(math.radians(45.0))
    assert "yaw 40.0 clamped to 45.0" in cmd.events[0]
    np.testing.assert_allclose(cmd.pose, perceiver_tcp_pose(
        BIRTH[0], math.radians(45.0), np.asarray(CFG.centre_world_m), CFG.radius_m,
        CFG.perceiver.T_world_base.matrix()), atol=1e-12)


def test_perceiver_step_is_limited(rig):
    _, _, p, _, layer = rig
    far = (math.radians(-80.0), math.radians(120.0))
    cur = p.tcp_pose()
    cmd = layer.perceiver_command(cur, BIRTH, far)
    assert cmd.pose is not None and "step scaled" in cmd.events[-1]
    assert np.linalg.norm(cmd.pose[:3, 3] - cur[:3, 3]) <= CFG.perceiver.max_step_m + 1e-9


def test_keep_out_zone_refuses_the_camera_and_cuts_the_actor(rig):
    _, _, p, a, _ = rig
    # A thin wall across the camera's way from yaw 60 (x 0.426 m) to yaw 75 (x 0.475 m) ...
    cam = CFG.replace(keep_out_low_world_m=(0.44, -0.3, 0.3),
                      keep_out_high_world_m=(0.46, 0.0, 0.4))
    layer = SafetyLayer(cam, p, a)
    cmd = layer.perceiver_command(p.tcp_pose(), BIRTH, (BIRTH[0], math.radians(75.0)),
                                  limit_step=False)
    assert cmd.pose is None and "keep-out" in cmd.events[-1]
    # ... and one 5 mm in front of the actor along +x.
    rest = np.asarray(CFG.actor.rest_world_m)
    act = CFG.replace(keep_out_low_world_m=tuple(rest + [0.005, -0.05, -0.05]),
                      keep_out_high_world_m=tuple(rest + [0.1, 0.05, 0.05]))
    layer = SafetyLayer(act, p, a)
    cmd = layer.actor_command(a.tcp_pose(), rest + [0.012, 0.0, 0.0])
    world = (CFG.actor.T_world_base.matrix() @ cmd.pose)[:3, 3]
    assert "keep-out" in cmd.events[-1]
    assert world[0] == pytest.approx(rest[0] + 0.004, abs=1e-6)  # 1 mm short of the zone


def test_actor_box_and_step_clamps(rig):
    _, ac, p, a, layer = rig
    rest = np.asarray(CFG.actor.rest_world_m)
    cmd = layer.actor_command(a.tcp_pose(), rest + [0.0, 0.0, 0.01])
    assert cmd.events == []
    cmd = layer.actor_command(a.tcp_pose(), rest + [0.05, 0.0, 0.0])
    w = (CFG.actor.T_world_base.matrix() @ cmd.pose)[:3, 3]
    assert "cut to 15.0 mm" in cmd.events[0]
    np.testing.assert_allclose(w, rest + [CFG.actor.max_step_m, 0, 0], atol=1e-12)
    cmd = layer.actor_command(a.tcp_pose(), rest + [0.0, 0.0, 10.0], limit_step=False)
    w = (CFG.actor.T_world_base.matrix() @ cmd.pose)[:3, 3]
    assert cmd.events == ["actor: target clamped to the rig's box"]
    assert w[2] == pytest.approx(CFG.actor.box_high_world_m[2])
    # The sim's EE box narrows the config's: the clamp is the sim's, as in training.
    layer.set_sim_box((rest - 0.01, rest + 0.01))
    assert layer.box_cut_m == {}
    cmd = layer.actor_command(a.tcp_pose(), rest + [0.0, 0.0, 10.0], limit_step=False)
    w = (CFG.actor.T_world_base.matrix() @ cmd.pose)[:3, 3]
    assert w[2] == pytest.approx(rest[2] + 0.01)
    assert cmd.events == ["actor: target clamped to the sim's EE box"]
    # Speed: moveL runs at the config's speed and acceleration.
    layer.execute(None, cmd)
    mv = [c for c in ac.calls if c[0] == "moveL"][-1][1]
    assert mv[1:] == (CFG.actor.speed_mps, CFG.actor.acceleration_mps2, True)


def test_a_rig_box_that_cuts_the_sim_box_is_named_and_its_clamps_told_apart(rig, caplog):
    _, _, _, a, layer = rig
    rest = np.asarray(CFG.actor.rest_world_m)
    hi = np.asarray(CFG.actor.box_high_world_m)
    # The sim's box reaches 40 mm above the rig's box and 25 mm past its +x side.
    sim_hi = hi + [0.025, 0.0, 0.04]
    with caplog.at_level("WARNING", logger="davs.real.safety"):
        layer.set_sim_box((rest - 0.05, sim_hi))
        layer.set_sim_box((rest - 0.05, sim_hi))  # the same cut again: one warning
        # the next scene's rest moves the amounts a little (sim backend): the same sides
        layer.set_sim_box((rest - 0.05, sim_hi + [0.002, 0.0, 0.002]))
    assert layer.box_cut_m == pytest.approx({"x high": 0.027, "z high": 0.042})
    warned = [r.getMessage() for r in caplog.records if "cuts the sim's EE box" in r.getMessage()]
    assert warned == ["the config's actor box cuts the sim's EE box (x high by 25 mm, z high "
                      "by 40 mm); the policy's targets beyond it are clamped. Widen "
                      "actor.box_*_world_m if the rig allows it"]
    # A target inside the sim's box but above the rig's: the rig's box clamps it.
    cmd = layer.actor_command(a.tcp_pose(), rest * [1, 1, 0] + [0, 0, hi[2] + 0.02],
                              limit_step=False)
    assert cmd.events == ["actor: target clamped to the rig's box"]
    # A target beyond both boxes in z is the rig's too (the rig's box is the tighter there).
    cmd = layer.actor_command(a.tcp_pose(), rest + [0.0, 0.0, 10.0], limit_step=False)
    assert cmd.events == ["actor: target clamped to the rig's box"]
    # Below the sim's box (which lies inside the rig's there) the clamp is the sim's.
    cmd = layer.actor_command(a.tcp_pose(), rest - [0.0, 0.0, 0.2], limit_step=False)
    assert cmd.events == ["actor: target clamped to the sim's EE box"]
    layer.set_sim_box((rest - 0.05, hi))  # the sim's box inside the rig's: no cut
    assert layer.box_cut_m == {}


@pytest.mark.parametrize("version", [3, 4])
def test_the_shipped_config_box_holds_the_lid_tote_sim_box(version):
    """The example rig's actor box holds CubeBagClean-v3's and -v4's EE box around its rest
    pose, so that their policies are never clamped by the example config (v3's was, by 46
    mm in z, before the fix)."""
    from davs.envs.config import VERSION_SETTINGS

    settings = VERSION_SETTINGS[version]
    rest = np.asarray(CFG.actor.rest_world_m)
    sim_box = (rest + np.asarray(settings["ee_box_low"]) * CFG.scale_m_per_unit,
               rest + np.asarray(settings["ee_box_high"]) * CFG.scale_m_per_unit)
    layer = SafetyLayer(CFG, None, None, sim_box_world_m=sim_box)
    assert layer.box_cut_m == {}
    np.testing.assert_allclose(layer.box_high_world_m, sim_box[1])


def test_exception_during_a_move_stops_both_arms(rig):
    pc, ac, p, a, layer = rig
    cmd = layer.perceiver_command(p.tcp_pose(), BIRTH, (BIRTH[0], BIRTH[1] + 0.02))
    pc.fail["getAsyncOperationProgress"] = RuntimeError("RTDE connection lost")
    with pytest.raises(RuntimeError, match="connection lost"):
        layer.execute(cmd, None)
    assert "stopL" in pc.names() and "stopL" in ac.names()


@pytest.mark.parametrize("bits,which", [(PROTECTIVE_STOP_BITS, "protective_stopped"),
                                        (EMERGENCY_STOP_BITS, "emergency_stopped"),
                                        (1 << 4, "safeguard_stopped"), (1 << 9, "fault")])
def test_stop_bits_halt_both_arms_and_are_never_unlocked(rig, bits, which):
    pc, ac, p, a, layer = rig

    def trip(c):  # the actor hits something while the perceiver moves
        ac.safety_bits = bits

    pc.on_poll = trip
    cmd = layer.perceiver_command(p.tcp_pose(), BIRTH, (BIRTH[0], BIRTH[1] + 0.02))
    with pytest.raises(SafetyStop, match=which):
        layer.execute(cmd, None)
    assert "stopL" in pc.names() and "stopL" in ac.names()
    # Latched: no further move is sent, even after the bits read normal again.
    ac.safety_bits = 1
    pc.on_poll = None
    n_moves = len([c for c in pc.calls if c[0] == "moveL"])
    with pytest.raises(SafetyStop, match="never unlocks"):
        layer.execute(layer.perceiver_command(p.tcp_pose(), BIRTH, BIRTH), None)
    assert len([c for c in pc.calls if c[0] == "moveL"]) == n_moves
    for c in (pc, ac):
        assert not any("nlock" in n or "Protective" in n or "reconnect" in n
                       for n in c.names())


def test_moves_refused_while_already_stopped(rig):
    pc, ac, p, a, layer = rig
    pc.safety_bits = PROTECTIVE_STOP_BITS
    with pytest.raises(SafetyStop, match="perceiver: safety status"):
        layer.execute(layer.perceiver_command(p.tcp_pose(), BIRTH, BIRTH), None)
    assert "moveL" not in pc.names() and "moveL" not in ac.names()


def test_close_runs_every_step_even_when_one_fails():
    c = FakeController("h")
    arm = ur.URArm("perceiver", CFG.perceiver.__class__(**{**CFG.perceiver.__dict__,
                                                          "host": "h"}), CFG.rtde,
                   fake_modules(c))
    c.fail["stopL"] = RuntimeError("boom")
    with pytest.raises(RuntimeError, match="boom"):
        arm.close()
    assert c.names()[-4:] == ["stopL", "stopScript", "disconnect[control]",
                              "disconnect[receive]"]


def test_arm_refuses_other_threads(rig):
    *_, p, _, _ = rig
    out = {}

    def use():
        try:
            p.tcp_pose()
        except RuntimeError as exc:
            out["err"] = str(exc)

    th = threading.Thread(target=use)
    th.start()
    th.join()
    assert "another thread" in out["err"]


def test_sigterm_inside_the_guard_stops_both_arms(rig):
    pc, ac, _, _, layer = rig
    with pytest.raises(Interrupted, match="SIGTERM"):
        with layer.guard():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)
    assert "stopL" in pc.names() and "stopL" in ac.names()
    assert signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None) or callable(
        signal.getsignal(signal.SIGTERM))


def test_unreachable_host_is_reported_fast_on_an_unused_loopback_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    t0 = time.monotonic()
    with pytest.raises(ur.RobotUnreachable, match=f"127.0.0.1:{port}"):
        ur.probe("127.0.0.1", port, timeout_s=2.0)
    assert time.monotonic() - t0 < 10


def test_unknown_host_with_the_fake_is_unreachable():
    with pytest.raises(ur.RobotUnreachable, match=f"no UR robot at {P_HOST}"):
        ur.connect_arms(CFG, fake_modules(FakeController("10.0.0.99")))


def test_safety_status_decoding():
    assert not SafetyStatus(1).halted and not SafetyStatus(0b11).halted
    assert SafetyStatus(PROTECTIVE_STOP_BITS).flags == ["protective_stopped",
                                                        "stopped_due_to_safety"]
    assert SafetyStatus(1 << 7).halted


def test_segment_box_entry_golden():
    lo, hi = np.zeros(3), np.ones(3)
    assert segment_box_entry(np.array([-1.0, 0.5, 0.5]), np.array([1.0, 0.5, 0.5]), lo,
                             hi) == pytest.approx(0.5)
    assert segment_box_entry(np.array([-1.0, 2.0, 0.5]), np.array([1.0, 2.0, 0.5]), lo,
                             hi) is None
    assert segment_box_entry(np.array([-1.0, 0.5, 0.5]), np.array([-0.1, 0.5, 0.5]), lo,
                             hi) is None


def test_fake_has_ur_rtdes_method_names():
    rc = pytest.importorskip("rtde_control")
    rr = pytest.importorskip("rtde_receive")
    for fake, real in ((FakeRTDEControlInterface, rc.RTDEControlInterface),
                       (FakeRTDEReceiveInterface, rr.RTDEReceiveInterface)):
        names = {n for n in vars(fake) if not n.startswith("_")}
        assert names <= set(dir(real)), names - set(dir(real))
    # And the ur backend calls nothing else.
    import inspect
    import re

    src = inspect.getsource(ur)
    called = set(re.findall(r"self\._[cr]\.(\w+)\(", src))
    assert called <= set(dir(rc.RTDEControlInterface)) | set(dir(rr.RTDEReceiveInterface))


def test_deploy_connects_the_arms_first_and_releases_them_on_failure():
    from davs.real.deploy import deploy

    pc = FakeController(P_HOST, tcp_pose=ur_pose_from_matrix(_birth_pose()))
    ac = FakeController(A_HOST, tcp_pose=ur_pose_from_matrix(_actor_rest_pose()))

    def no_operator():
        raise ValueError("no operator")

    with pytest.raises(ValueError, match="no operator"):
        deploy("results/v0/clean_fixcam_fixee/davs_seed0", backend="ur",
               ur_modules=fake_modules(pc, ac), confirm=lambda t: True,
               operator_check=no_operator)
    for c in (pc, ac):  # connected, then closed without a single move
        assert c.names()[:2] == ["RTDEControlInterface", "RTDEReceiveInterface"]
        assert c.names()[-3:] == ["stopScript", "disconnect[control]", "disconnect[receive]"]
        assert "moveL" not in c.names()
