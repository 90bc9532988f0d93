"""Robot interfaces: one protocol, a dry-run robot, and the real UR5e over ``ur_rtde``.

:class:`RobotInterface` is what the closed loop drives; the MuJoCo twin (``s2r.scene``)
implements the same protocol. Joint vectors are 6 angles in rad (``shoulder_pan`` ..
``wrist_3``), times in seconds.

Semantics of :meth:`RobotInterface.servo_q` ``(q, duration)``: move towards ``q`` so
that it is reached ``duration`` seconds after the call, by linear interpolation in joint
space from the last commanded joints. The real robot streams the segment in the
background (``servoJ`` at 500 Hz) and returns at once; simulators and the dry run
advance their (simulated) time by ``duration`` before returning. A new ``servo_q``
replaces the segment under way (it starts from the joints commanded at that instant).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.core.errors import S2RError, SafetyError
from s2r.robot.safety import SafetyEnvelope

logger = logging.getLogger("s2r.robot")

#: ur_rtde ``getSafetyMode`` values (UR e-Series); 1 NORMAL and 2 REDUCED allow motion.
SAFETY_MODES = {
    1: "NORMAL",
    2: "REDUCED",
    3: "PROTECTIVE_STOP",
    4: "RECOVERY",
    5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP",
    8: "VIOLATION",
    9: "FAULT",
    10: "VALIDATE_JOINT_ID",
    11: "UNDEFINED_SAFETY_MODE",
    12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
MOTION_OK_MODES = (1, 2)


@dataclass
class RobotStatus:
    """``ok``: the robot accepts motion; ``mode``: a short state name; ``message``: why not."""

    ok: bool
    mode: str
    message: str = ""


@runtime_checkable
class RobotInterface(Protocol):
    """What the closed loop needs from a robot (real, simulated or dry-run)."""

    #: Low-level control period in seconds (0.002 on the UR e-Series).
    control_period_s: float

    def connect(self) -> None:
        """Open the connection (idempotent)."""

    def get_q(self) -> NDArray[np.float64]:
        """Measured joint angles (6, rad)."""

    def servo_q(self, q: ArrayLike, duration: float) -> None:
        """Stream towards ``q`` (6, rad), arriving ``duration`` s from now (see module doc)."""

    def move_q(self, q: ArrayLike, speed: float = 0.5, accel: float = 0.5) -> None:
        """Blocking point-to-point joint move (speed rad/s, accel rad/s^2); ends streaming first."""

    def stop(self) -> None:
        """Stop motion now (decelerate, end streaming)."""

    def status(self) -> RobotStatus:
        """Whether the robot can move (no protective/emergency stop)."""

    def close(self) -> None:
        """Stop and release the connection."""


def _q6(q: ArrayLike, what: str = "joint command") -> NDArray[np.float64]:
    qa = np.asarray(q, dtype=float).reshape(-1)
    if qa.shape != (6,) or not np.all(np.isfinite(qa)):
        raise S2RError(f"{what} must be 6 finite angles (rad), got {np.asarray(q).tolist()}")
    return qa


# ---------------------------------------------------------------------------------------
@dataclass
class CommandRecord:
    """One command seen by :class:`DryRunRobot`."""

    t: float
    kind: str
    q: list[float] | None
    duration: float = 0.0


class DryRunRobot:
    """A robot that only logs commands and integrates joints as commanded (no hardware).

    ``servo_q`` jumps the state to the (safety-checked) target and advances the simulated
    clock ``t`` by ``duration``; ``commands`` holds every command.
    """

    control_period_s = 0.002

    def __init__(self, q0: ArrayLike | None = None, envelope: SafetyEnvelope | None = None) -> None:
        from s2r.robot.ik import HOME_Q

        self.q = _q6(HOME_Q if q0 is None else q0, "initial joints").copy()
        self.envelope = envelope
        self.t = 0.0
        self.commands: list[CommandRecord] = []
        self._stopped = False

    def connect(self) -> None:
        self.commands.append(CommandRecord(self.t, "connect", None))

    def get_q(self) -> NDArray[np.float64]:
        return self.q.copy()

    def servo_q(self, q: ArrayLike, duration: float) -> None:
        qa = _q6(q)
        if duration <= 0:
            raise S2RError(f"servo_q duration must be positive seconds, got {duration}")
        if self.envelope is not None:
            qa = self.envelope.check_joints(qa, self.t + duration, self.q).value
        self.commands.append(CommandRecord(self.t, "servo_q", qa.tolist(), duration))
        logger.debug("dry-run servo_q %s over %.3f s", np.round(qa, 4).tolist(), duration)
        self.q = qa.copy()
        self.t += duration
        self._stopped = False

    def move_q(self, q: ArrayLike, speed: float = 0.5, accel: float = 0.5) -> None:
        qa = _q6(q)
        if self.envelope is not None:
            self.envelope.reset()
            lo, hi = np.asarray(self.envelope.config.q_lower), np.asarray(self.envelope.config.q_upper)
            if np.any(qa < lo) or np.any(qa > hi):
                raise SafetyError(f"move_q target {np.round(qa, 4).tolist()} rad is outside the joint limits")
        dur = float(np.max(np.abs(qa - self.q))) / max(speed, 1e-9)
        self.commands.append(CommandRecord(self.t, "move_q", qa.tolist(), dur))
        self.q = qa.copy()
        self.t += dur

    def stop(self) -> None:
        self.commands.append(CommandRecord(self.t, "stop", None))
        self._stopped = True

    def status(self) -> RobotStatus:
        return RobotStatus(True, "DRY_RUN")

    def close(self) -> None:
        self.commands.append(CommandRecord(self.t, "close", None))

    def __enter__(self) -> "DryRunRobot":
        self.connect()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ---------------------------------------------------------------------------------------
@dataclass
class RTDEConfig:
    """Settings of the ur_rtde streaming (seconds, rad)."""

    host: str = "192.168.1.10"
    #: RTDE control frequency (Hz); 500 on e-Series.
    frequency_hz: float = 500.0
    #: servoJ arguments: lookahead_time in [0.03, 0.2] s, gain in [100, 2000].
    lookahead_time: float = 0.1
    gain: float = 300.0
    #: Controller-side watchdog: the script stops if commands arrive below this rate (Hz); 0 = off.
    watchdog_min_hz: float = 10.0
    #: Software watchdog: if no servo_q arrives for this long after a segment ends, stop (s).
    command_timeout_s: float = 1.0
    #: Check the safety mode every this many control cycles.
    safety_check_every: int = 5
    #: Stream in a background thread (True for real use); False streams inside servo_q (tests).
    threaded: bool = True
    #: moveJ defaults (rad/s, rad/s^2) and servoStop deceleration (rad/s^2).
    move_speed: float = 0.5
    move_accel: float = 0.5
    stop_decel: float = 2.0


class URRTDERobot:
    """The real UR5e over ``ur_rtde`` (servoJ streaming with linear interpolation).

    ``control``/``receive``/``dashboard`` may be injected (tests pass fakes); otherwise
    :meth:`connect` creates ``rtde_control.RTDEControlInterface``,
    ``rtde_receive.RTDEReceiveInterface`` and ``dashboard_client.DashboardClient``
    (``pip install ur_rtde``). Every streamed joint target goes through ``envelope``.
    """

    def __init__(
        self,
        config: RTDEConfig | None = None,
        envelope: SafetyEnvelope | None = None,
        control: Any = None,
        receive: Any = None,
        dashboard: Any = None,
        clock: Any = time.monotonic,
    ) -> None:
        self.config = config or RTDEConfig()
        self.control_period_s = 1.0 / self.config.frequency_hz
        self.envelope = envelope
        self.control, self.receive, self.dashboard = control, receive, dashboard
        self.clock = clock
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._running = False
        self._fault: str | None = None
        # streaming state: segment from _q_start to _q_goal over _n cycles, _k done
        self._q_cmd: NDArray[np.float64] | None = None
        self._q_start: NDArray[np.float64] | None = None
        self._q_goal: NDArray[np.float64] | None = None
        self._n = 0
        self._k = 0
        self._idle_cycles = 0
        self._cycle_count = 0
        self.servo_count = 0

    # -- connection ----------------------------------------------------------------------
    def connect(self) -> None:
        c = self.config
        if self.control is None or self.receive is None:
            try:
                import rtde_control
                import rtde_receive
            except ImportError:
                raise S2RError("the real robot needs ur_rtde: pip install 's2r[ur]' (or ur_rtde)") from None
            try:
                if self.receive is None:
                    self.receive = rtde_receive.RTDEReceiveInterface(c.host)
                if self.control is None:
                    self.control = rtde_control.RTDEControlInterface(c.host, c.frequency_hz)
            except RuntimeError as exc:
                raise S2RError(
                    f"cannot connect to the UR5e at {c.host} over RTDE ({exc}); check the address, the network "
                    "and that the robot is in remote control"
                ) from None
        if self.dashboard is None:
            try:
                import dashboard_client

                self.dashboard = dashboard_client.DashboardClient(c.host)
                self.dashboard.connect()
            except Exception:  # the dashboard is only needed for recovery
                self.dashboard = None
        if c.watchdog_min_hz > 0 and hasattr(self.control, "setWatchdog"):
            self.control.setWatchdog(c.watchdog_min_hz)
        self._fault = None
        st = self.status()
        if not st.ok:
            raise SafetyError(f"UR5e at {c.host} cannot move: {st.message}")

    def _require(self) -> None:
        if self.control is None or self.receive is None:
            raise S2RError("URRTDERobot is not connected: call connect() first")

    def get_q(self) -> NDArray[np.float64]:
        self._require()
        return np.asarray(self.receive.getActualQ(), dtype=float)

    def status(self) -> RobotStatus:
        self._require()
        if self.receive.isProtectiveStopped():
            return RobotStatus(False, "PROTECTIVE_STOP", "the robot is protective-stopped (clear it on the pendant)")
        mode = int(self.receive.getSafetyMode())
        name = SAFETY_MODES.get(mode, f"MODE_{mode}")
        if mode not in MOTION_OK_MODES:
            return RobotStatus(False, name, f"safety mode {mode} ({name})")
        if self._fault:
            return RobotStatus(False, "FAULT", self._fault)
        return RobotStatus(True, name)

    # -- streaming -----------------------------------------------------------------------
    def servo_q(self, q: ArrayLike, duration: float) -> None:
        self._require()
        qa = _q6(q)
        if not (duration > 0 and math.isfinite(duration)):
            raise S2RError(f"servo_q duration must be positive seconds, got {duration}")
        if self._fault:
            raise SafetyError(f"UR5e stopped: {self._fault}; call recover() or clear it on the pendant")
        with self._lock:
            if self._q_cmd is None:
                self._q_cmd = self.get_q()
            if self.envelope is not None:
                qa = self.envelope.check_joints(qa, None, self._q_cmd).value
                # speed limit over the whole segment
                speed = float(np.max(np.abs(qa - self._q_cmd))) / duration
                lim = self.envelope.config.max_joint_speed
                if speed > lim:
                    if self.envelope.config.mode == "refuse":
                        raise SafetyError(
                            f"joint command refused: joint speed {speed:.3f} rad/s > maximum {lim:.3f} rad/s"
                        )
                    duration = float(np.max(np.abs(qa - self._q_cmd))) / lim
            self._q_start = self._q_cmd.copy()
            self._q_goal = qa.copy()
            self._n = max(1, int(round(duration / self.control_period_s)))
            self._k = 0
            self._idle_cycles = 0
        if self.config.threaded:
            self._ensure_thread()
        else:
            while self._k < self._n and not self._fault:
                self._cycle()
            if self._fault:
                raise SafetyError(f"UR5e stopped during servo_q: {self._fault}")

    def _cycle(self) -> None:
        """One control period: next interpolated target -> servoJ, safety and watchdog checks."""
        c = self.config
        ctrl = self.control
        t0 = ctrl.initPeriod()
        try:
            self._cycle_count += 1
            if self._cycle_count % max(1, c.safety_check_every) == 0:
                st = self.status()
                if not st.ok:
                    self._enter_fault(st.message)
                    return
            with self._lock:
                if self._q_goal is None:
                    return
                if self._k < self._n:
                    self._k += 1
                    a = self._k / self._n
                    self._q_cmd = self._q_start + a * (self._q_goal - self._q_start)
                else:
                    self._idle_cycles += 1
                    if self._idle_cycles * self.control_period_s > c.command_timeout_s:
                        self._enter_fault(f"no servo_q command for {c.command_timeout_s:.2f} s (watchdog)")
                        return
                q_send = self._q_cmd.tolist()
            ctrl.servoJ(q_send, 0.0, 0.0, self.control_period_s, c.lookahead_time, c.gain)
            self.servo_count += 1
            if c.watchdog_min_hz > 0 and hasattr(ctrl, "kickWatchdog"):
                ctrl.kickWatchdog()
        finally:
            ctrl.waitPeriod(t0)

    def _enter_fault(self, why: str) -> None:
        logger.error("UR5e streaming stopped: %s", why)
        with self._lock:
            self._q_goal = None
        try:
            self.control.servoStop(self.config.stop_decel)
        except Exception as exc:  # pragma: no cover - best effort
            logger.error("servoStop failed: %s", exc)
        self._fault = why  # set last: whoever sees the fault also sees the stop

    def _ensure_thread(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._running = True
        self._thread = threading.Thread(target=self._run, name="ur-rtde-servo", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while self._running and not self._fault:
            try:
                self._cycle()
            except Exception as exc:
                self._enter_fault(f"streaming error: {exc}")
        self._running = False

    def _end_streaming(self) -> None:
        self._running = False
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None
        with self._lock:
            self._q_goal = None
            self._q_cmd = None

    # -- blocking moves, stop, recovery ---------------------------------------------------
    def move_q(self, q: ArrayLike, speed: float | None = None, accel: float | None = None) -> None:
        self._require()
        qa = _q6(q)
        if self.envelope is not None:
            lo, hi = np.asarray(self.envelope.config.q_lower), np.asarray(self.envelope.config.q_upper)
            bad = np.flatnonzero((qa < lo) | (qa > hi))
            if bad.size:
                j = int(bad[0])
                raise SafetyError(f"move_q refused: joint {j + 1} = {qa[j]:.4f} rad outside [{lo[j]:.4f}, {hi[j]:.4f}]")
            self.envelope.reset()
        st = self.status()
        if not st.ok:
            raise SafetyError(f"UR5e cannot move: {st.message}")
        self._end_streaming()
        self.control.servoStop(self.config.stop_decel)  # servoStop before moveJ
        ok = self.control.moveJ(qa.tolist(), speed or self.config.move_speed, accel or self.config.move_accel)
        if ok is False:
            raise S2RError(f"moveJ to {np.round(qa, 4).tolist()} rad failed (check the robot log)")

    def stop(self) -> None:
        if self.control is None:
            return
        self._end_streaming()
        self.control.servoStop(self.config.stop_decel)

    def recover(self) -> None:
        """Clear a protective stop via the dashboard (if connected) and forget the fault."""
        self._require()
        if self.receive.isProtectiveStopped():
            if self.dashboard is None:
                raise SafetyError("the robot is protective-stopped and no dashboard client is connected")
            self.dashboard.closeSafetyPopup()
            self.dashboard.unlockProtectiveStop()
        self._fault = None
        if self.envelope is not None:
            self.envelope.reset()

    def close(self) -> None:
        if self.control is None:
            return
        try:
            self.stop()
            if hasattr(self.control, "stopScript"):
                self.control.stopScript()
        finally:
            for obj in (self.control, self.receive):
                if hasattr(obj, "disconnect"):
                    obj.disconnect()

    def __enter__(self) -> "URRTDERobot":
        self.connect()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
