"""Robot interfaces: protocol conformance, dry run, and URRTDERobot against a fake ur_rtde."""

from __future__ import annotations

import time

import numpy as np
import pytest

from s2r.core.errors import S2RError, SafetyError
from s2r.robot.ik import HOME_Q
from s2r.robot.interfaces import DryRunRobot, RobotInterface, RTDEConfig, URRTDERobot
from s2r.robot.safety import SafetyConfig, SafetyEnvelope


class FakeControl:
    """Stands in for rtde_control.RTDEControlInterface: records every call."""

    def __init__(self, receive: "FakeReceive") -> None:
        self.receive = receive
        self.calls: list[tuple] = []
        self.servo_targets: list[list[float]] = []
        self.periods = 0

    def initPeriod(self) -> int:
        self.periods += 1
        self.calls.append(("initPeriod",))
        return self.periods

    def waitPeriod(self, t0: int) -> None:
        self.calls.append(("waitPeriod", t0))

    def servoJ(self, q, speed, accel, t, lookahead, gain) -> bool:
        self.calls.append(("servoJ", t, lookahead, gain))
        self.servo_targets.append(list(q))
        self.receive.q = np.array(q)
        return True

    def servoStop(self, a: float = 10.0) -> bool:
        self.calls.append(("servoStop", a))
        return True

    def moveJ(self, q, speed, accel) -> bool:
        self.calls.append(("moveJ", list(q), speed, accel))
        self.receive.q = np.array(q)
        return True

    def setWatchdog(self, hz: float) -> bool:
        self.calls.append(("setWatchdog", hz))
        return True

    def kickWatchdog(self) -> bool:
        return True

    def stopScript(self) -> None:
        self.calls.append(("stopScript",))

    def disconnect(self) -> None:
        self.calls.append(("disconnect",))


class FakeReceive:
    def __init__(self, q0) -> None:
        self.q = np.array(q0, dtype=float)
        self.protective = False
        self.mode = 1

    def getActualQ(self) -> list[float]:
        return self.q.tolist()

    def isProtectiveStopped(self) -> bool:
        return self.protective

    def getSafetyMode(self) -> int:
        return self.mode


class FakeDashboard:
    def __init__(self, receive: FakeReceive) -> None:
        self.receive = receive
        self.unlocked = 0

    def closeSafetyPopup(self) -> None:
        pass

    def unlockProtectiveStop(self) -> None:
        self.unlocked += 1
        self.receive.protective = False
        self.receive.mode = 1


def make_robot(threaded: bool = False, envelope: SafetyEnvelope | None = None, **cfg):
    rec = FakeReceive(HOME_Q)
    ctrl = FakeControl(rec)
    dash = FakeDashboard(rec)
    robot = URRTDERobot(RTDEConfig(threaded=threaded, **cfg), envelope, control=ctrl, receive=rec, dashboard=dash)
    robot.connect()
    return robot, ctrl, rec, dash


def test_protocol_conformance() -> None:
    assert isinstance(DryRunRobot(), RobotInterface)
    robot, *_ = make_robot()
    assert isinstance(robot, RobotInterface)


def test_dry_run_integrates_and_logs() -> None:
    env = SafetyEnvelope(SafetyConfig(max_joint_speed=1.0, mode="clamp"))
    r = DryRunRobot(envelope=env)
    q1 = HOME_Q + 0.05
    r.servo_q(q1, 0.1)
    np.testing.assert_allclose(r.get_q(), q1)
    assert r.t == pytest.approx(0.1)
    r.servo_q(q1 + 0.5, 0.1)  # 5 rad/s requested -> clamped to 1 rad/s
    np.testing.assert_allclose(r.get_q(), q1 + 0.1)
    r.stop()
    assert [c.kind for c in r.commands] == ["servo_q", "servo_q", "stop"]
    with pytest.raises(S2RError):
        r.servo_q([0, 0, 0], 0.1)


def test_servo_streams_linear_interpolation_at_500hz() -> None:
    robot, ctrl, rec, _ = make_robot()
    q0 = HOME_Q.copy()
    q1 = q0 + np.array([0.01, -0.02, 0.03, 0.0, 0.0, 0.05])
    robot.servo_q(q1, 0.1)
    assert len(ctrl.servo_targets) == 50  # 0.1 s at 500 Hz
    T = np.array(ctrl.servo_targets)
    np.testing.assert_allclose(T[-1], q1, atol=1e-12)
    np.testing.assert_allclose(T[0], q0 + (q1 - q0) / 50, atol=1e-12)
    np.testing.assert_allclose(np.diff(T, axis=0), np.tile((q1 - q0) / 50, (49, 1)), atol=1e-12)
    servo_calls = [c for c in ctrl.calls if c[0] == "servoJ"]
    assert servo_calls[0][1:] == (0.002, 0.1, 300.0)
    # every cycle is framed by initPeriod / waitPeriod
    assert sum(c[0] == "initPeriod" for c in ctrl.calls) == sum(c[0] == "waitPeriod" for c in ctrl.calls) == 50
    assert ("setWatchdog", 10.0) in ctrl.calls
    # a second segment starts from the last commanded joints
    robot.servo_q(q1 + 0.01, 0.02)
    np.testing.assert_allclose(ctrl.servo_targets[50], q1 + 0.01 / 10, atol=1e-12)


def test_protective_stop_stops_streaming_and_recovers() -> None:
    robot, ctrl, rec, dash = make_robot(safety_check_every=1)
    robot.servo_q(HOME_Q + 0.01, 0.02)
    rec.protective = True
    with pytest.raises(SafetyError, match="protective-stopped"):
        robot.servo_q(HOME_Q + 0.02, 0.1)
    assert ("servoStop", 2.0) in ctrl.calls
    assert not robot.status().ok and robot.status().mode == "PROTECTIVE_STOP"
    with pytest.raises(SafetyError, match="recover"):
        robot.servo_q(HOME_Q, 0.1)
    robot.recover()
    assert dash.unlocked == 1 and robot.status().ok
    rec.mode = 6
    assert robot.status().mode == "SYSTEM_EMERGENCY_STOP"


def test_move_q_stops_servo_first_and_checks_limits() -> None:
    env = SafetyEnvelope(SafetyConfig())
    robot, ctrl, rec, _ = make_robot(envelope=env)
    robot.servo_q(HOME_Q + 0.01, 0.01)
    robot.move_q(HOME_Q)
    names = [c[0] for c in ctrl.calls]
    i = names.index("moveJ")
    assert names[i - 1] == "servoStop"
    with pytest.raises(SafetyError, match=r"joint 3 = 4\.0000 rad"):
        robot.move_q([0, 0, 4.0, 0, 0, 0])


def test_servo_refuses_too_fast_segment() -> None:
    env = SafetyEnvelope(SafetyConfig(max_joint_speed=1.0, max_joint_step_rad=1.0))
    robot, ctrl, _, _ = make_robot(envelope=env)
    with pytest.raises(SafetyError, match=r"joint speed 5\.000 rad/s > maximum 1\.000"):
        robot.servo_q(HOME_Q + np.array([0.5, 0, 0, 0, 0, 0]), 0.1)
    assert ctrl.servo_targets == []


def test_threaded_streaming_and_watchdog() -> None:
    robot, ctrl, rec, _ = make_robot(threaded=True, command_timeout_s=0.05)
    ctrl.waitPeriod = lambda t0: time.sleep(0.002)  # type: ignore[method-assign]
    q1 = HOME_Q + 0.02
    robot.servo_q(q1, 0.02)
    deadline = time.time() + 3.0
    while robot.status().ok and time.time() < deadline:
        time.sleep(0.01)
    # the segment was streamed to its end, then the watchdog stopped the robot
    np.testing.assert_allclose(ctrl.servo_targets[-1], q1, atol=1e-12)
    assert len(ctrl.servo_targets) >= 10
    assert "watchdog" in robot.status().message
    assert any(c[0] == "servoStop" for c in ctrl.calls)
    robot.close()
    assert ("stopScript",) in ctrl.calls


def test_not_connected_and_missing_ur_rtde() -> None:
    robot = URRTDERobot(RTDEConfig(host="10.255.255.1"))
    with pytest.raises(S2RError, match="not connected"):
        robot.get_q()
    try:
        import rtde_control  # noqa: F401
    except ImportError:
        with pytest.raises(S2RError, match="ur_rtde"):
            robot.connect()
