"""The nodes' firmware rules (thesis 4.1.1, 6.4, 7.2) and the digital-twin rig they run on.

:class:`NodeFirmware` is one pneumatic control module: it takes decoded protocol frames
(:class:`~msplab.hardware.protocol.Frame`) and, once per 10 ms sample, reports its
encoder and status and decides its valve. :class:`TwinRig` is the master and its slaves
on the nonlinear digital twin (:mod:`msplab.twin`); it knows nothing of buses, so the
in-process interface (:class:`~msplab.hardware.interface.TwinPlatform`) and the bus node
(:mod:`msplab.hardware.node`) run the very same rules.

Timing model
------------
A node's life is a sequence of samples k at t_k = k T (T = 10 ms). Each sample is

``begin_tick``
    read the encoder at t_k, flag a timing violation, broadcast ``Position`` (position at
    t_k; the valve held over the sample before);
the command window
    PC frames arrive; each is handled in arrival order and stamped with sample k;
``end_tick``
    decide the valve for [t_k, t_{k+1}) and integrate the twin over it (one implicit
    Euler sample of :meth:`msplab.twin.Twin.step`, its own substeps). An
    ``EmergencyStop`` that arrives after it, before the next broadcast (a real-time node
    integrates ahead), still acts in sample k: the node closes its valve on receipt, and the
    sample is integrated again with it closed.

So the PC's command computed from the position of t_k acts over the same sample (the rig
updates its DAC on receipt, a millisecond or two after the broadcast, which the 10 ms
zero-order hold of the twin does not resolve). Who closes the window is the runner's
business: a lockstep PC (``TwinClock`` frame), a real-time clock (a fixed delay after the
broadcast), or the in-process interface's next ``read``.

Rules
-----
- A valve command, a reference and a jog are held for :data:`HOLD_SAMPLES` samples
  (20 ms) after the sample they arrived in; then the valve closes (5 V) and the node
  counts a watchdog trip. A command that arrived in sample j is last used over
  [t_{j+1}, t_{j+2}); the valve is closed from t_{j+2} = 20 ms after the command.
- ``seq`` counters: a duplicate or older frame is discarded and counted.
- A timing violation is flagged when a position goes out with no PC update since the
  previous one; with the reference buffer on, when the buffer holds no reference for
  the sample (once the buffered references have begun).
- Lock-down (master, with both slaves present): the master reads all three strokes;
  roll or pitch beyond 30 degrees closes every valve and makes every node ignore PC
  valve and reference updates until both are back under; only the jog moves a cylinder.
- Emergency stop: every valve closed, latched until the node is armed again.
- Reference mode: the onboard controller is the thesis's SLMC
  (:class:`msplab.platform.slmc.SLMC`, Table 7.1 values per cylinder, with its reference
  monitoring of 6.4), or the same law compiled from generated C
  (:class:`msplab.codegen.GeneratedSLMC`, ``TwinRig(..., onboard=DIR)``), as the thesis's
  nodes ran it; control-variable updates reconfigure it. Or the MPC + EKF from generated C
  (:class:`msplab.codegen.onboard_mpc.OnboardMPC`), whose preview is the buffered stream.
- A frame the node cannot apply (a ``NodeCommand`` of no known command; a
  ``ControlUpdate`` of no known mode, or whose control variables the onboard controller
  refuses, e.g. offsets other than a compiled MPC's) is dropped whole, counted and logged:
  the node keeps its settings, mode and held commands, and goes on.
- An encoder reading that jumps more than :data:`MAX_SPEED` times T is not fed to the
  onboard controller (:class:`GlitchGuard`).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from msplab import twin as twin_module
from msplab.codegen import GeneratedSLMC
from msplab.codegen.onboard_mpc import OnboardMPC, onboard_controller
from msplab.hardware.protocol import (
    FIRMWARE_VERSION,
    MASTER,
    NODES,
    TICK_MODULUS,
    VALVE_CLOSED,
    Frame,
    Mode,
    NodeCommand,
    dac_voltage,
    seq_newer,
    unwrap_tick,
)
from msplab.models.parameters import Parameters, resolve
from msplab.platform.controller import ControllerError
from msplab.platform.slmc import SLMC

SAMPLE_TIME = twin_module.SAMPLE_TIME
"""Node sample period, s."""
HOLD_SAMPLES = 2
"""A command is held this many samples (20 ms) after the sample it arrived in."""
JOG_DELTA = 0.05
"""Jog valve opening beyond the friction-function offset, V (a few cm/s)."""
MAX_SPEED = 3.0
"""Fastest plausible piston speed, m/s (thesis 3.2: about 1.5 m/s); a faster jump is a glitch."""
GLITCH_PERSIST = 3
"""Consecutive mutually consistent readings after which a jump is accepted as real."""
BUFFER_LIMIT = 255
"""Most samples a buffered reference may lie ahead of the node, samples."""
INDEX_POSITION = 0.6
"""Where the encoder's index mark lies, m from the retracted end (the twin's choice)."""
_COMMANDS = frozenset(int(c) for c in NodeCommand)
"""``NodeCommand.command`` values a node acts on."""
_MODES = frozenset(int(m) for m in Mode)
"""``ControlUpdate.mode`` values a node acts on."""

log = logging.getLogger(__name__)


class GlitchGuard:
    """Holds back encoder readings that jump faster than a piston can move.

    A reading more than ``max_speed * dt`` from the last accepted one is a glitch: the
    last accepted value is returned instead. If ``persist`` consecutive readings agree
    with each other (each within the limit of the one before) the jump was real (lost
    counts, re-zeroed encoder) and the new level is accepted.

    Parameters
    ----------
    max_speed : float
        Fastest plausible speed, m/s.
    dt : float
        Sample period, s.
    persist : int
        Consistent readings needed to accept a jump.
    """

    def __init__(self, max_speed: float = MAX_SPEED, dt: float = SAMPLE_TIME, persist: int = GLITCH_PERSIST):
        self.limit = max_speed * dt
        self.persist = persist
        self.reset()

    def reset(self) -> None:
        """Forget the accepted value (the next reading is accepted)."""
        self.accepted = math.nan
        self._last_raw = math.nan
        self._streak = 0

    def __call__(self, y: float) -> tuple[float, bool]:
        """``(value to use, m; True if y was held back as a glitch)`` for a reading ``y`` (m)."""
        if not math.isfinite(y):
            return self.accepted, True
        if not math.isfinite(self.accepted) or abs(y - self.accepted) <= self.limit:
            self.accepted, self._last_raw, self._streak = y, y, 0
            return y, False
        self._streak = self._streak + 1 if abs(y - self._last_raw) <= self.limit and self._streak else 1
        self._last_raw = y
        if self._streak >= self.persist:
            self.accepted, self._streak = y, 0
            return y, False
        return self.accepted, True


@dataclass(frozen=True)
class EncoderGlitch:
    """A fault of a node's encoder: ``counts`` added to its reading for ``samples`` samples.

    Attributes
    ----------
    node : int
        Node id.
    tick : int
        First sample of the glitch.
    counts : int
        Jump, encoder counts (15 pi / 128 mm each).
    samples : int
        Length of the glitch, samples (a large number: counts lost for good).
    """

    node: int
    tick: int
    counts: int
    samples: int = 1


@dataclass
class _Held:
    """A command value and the sample it arrived in."""

    value: float
    tick: int


class NodeFirmware:
    """One node's rules (module docstring), independent of how frames reach it.

    Parameters
    ----------
    node : int
        Node id (cylinder number).
    controller : SLMC, GeneratedSLMC or OnboardMPC
        The onboard position controller used in reference mode (``configure`` takes the
        control variables of a ``ControlUpdate``; its ``preview`` samples of reference come
        from the buffer, :meth:`_preview`).
    V_hi, V_low : float
        The cylinder's valve offsets, V (for the jog voltage).

    Attributes
    ----------
    counters : collections.Counter
        ``duplicates``, ``out_of_order``, ``late`` (buffered reference for a past sample),
        ``ahead`` (buffered reference more than :data:`BUFFER_LIMIT` samples ahead: dropped; a
        node running that far behind the PC's clock),
        ``timing_violations``, ``watchdog_trips``, ``glitches``, ``controller_errors``,
        ``ignored`` (PC updates dropped in lock-down, estop or disarmed), ``rejected`` (frames
        the node cannot apply, module docstring).
    """

    def __init__(self, node: int, controller: SLMC | GeneratedSLMC | OnboardMPC, V_hi: float, V_low: float) -> None:
        self.node = node
        self.controller = controller
        self.V_hi, self.V_low = V_hi, V_low
        self.counters: Counter = Counter()
        self.guard = GlitchGuard()
        self.armed = False
        self.estop = False
        self.lockdown = False
        self.mode = Mode.VALVE
        self.buffer_samples = 0
        self.encoder_offset = 0
        self.last_command_tick = -1
        self._zero_request = False
        self._x_prev = math.nan
        self.index_pulse = False
        self.position = math.nan
        self._seq: dict[str, int | None] = {}
        self._clear_commands()
        self.valve = VALVE_CLOSED
        self.tripped = False
        self._updates = 0
        self._broadcasts_since_arm = 0
        self.timing_violation = False

    def _clear_commands(self) -> None:
        self._valve_cmd: _Held | None = None
        self._reference: _Held | None = None
        self._buffer: dict[int, float] = {}
        self._jog: _Held | None = None
        self._seq.pop("ValveCommand", None)
        self._seq.pop("ReferenceCommand", None)
        self.controller.reset()
        self.guard.reset()

    def _accept_seq(self, name: str, seq: int) -> bool:
        order = seq_newer(seq, self._seq.get(name))
        if order <= 0:
            self.counters["duplicates" if order == 0 else "out_of_order"] += 1
            return False
        self._seq[name] = seq
        return True

    def handle(self, frame: Frame, tick: int) -> None:
        """Apply one PC frame that arrived in sample ``tick``."""
        s = frame.signals
        if frame.name == "EmergencyStop":
            self.estop = True
            self._clear_commands()
        elif frame.name == "NodeCommand":
            if s["command"] not in _COMMANDS:
                self._reject(frame, f"command {s['command']!r}: allowed {sorted(_COMMANDS)}")
                return
            if not self._accept_seq("NodeCommand", s["seq"]):
                return
            self._command(NodeCommand(s["command"]), s["argument"], tick)
        elif frame.name == "ControlUpdate":
            if s["mode"] not in _MODES:
                self._reject(frame, f"mode {s['mode']!r}: allowed {sorted(_MODES)}")
                return
            try:
                self.controller.configure(phi=s["phi"], c1=s["c1"], c2=s["c2"], V_hi=s["V_hi"], V_low=s["V_low"])
            except ControllerError as err:
                self._reject(frame, str(err))
                return
            self.V_hi, self.V_low = s["V_hi"], s["V_low"]
            mode = Mode(s["mode"])
            if mode != self.mode:
                self.mode = mode
                self._clear_commands()
        elif frame.name in ("ValveCommand", "ReferenceCommand"):
            if not self._accept_seq(frame.name, s["seq"]):
                return
            self._updates += 1
            if not self.armed or self.estop or self.lockdown:
                self.counters["ignored"] += 1
                return
            if frame.name == "ValveCommand":
                self._valve_cmd = _Held(s["valve_voltage"], tick)
                self.last_command_tick = tick
            elif self.buffer_samples:
                target = unwrap_tick(s["tick"], tick)
                if target < tick:
                    self.counters["late"] += 1
                elif target - tick <= BUFFER_LIMIT:
                    self._buffer[target] = s["reference"]
                else:
                    self.counters["ahead"] += 1
            else:
                self._reference = _Held(s["reference"], tick)
                self.last_command_tick = tick

    def _reject(self, frame: Frame, why: str) -> None:
        """Drop a PC frame the node cannot apply: counted (``rejected``) and logged; nothing changes."""
        self.counters["rejected"] += 1
        log.warning("node %d: %s %s rejected, settings and commands unchanged: %s", self.node, frame.name, frame.signals, why)

    def _command(self, command: NodeCommand, argument: int, tick: int) -> None:
        if command == NodeCommand.ARM:
            self.armed, self.estop = True, False
            self._broadcasts_since_arm = 0
            self._clear_commands()
        elif command == NodeCommand.DISARM:
            self.armed = False
            self._clear_commands()
        elif command == NodeCommand.ZERO_ENCODER:
            self._zero_request = True
        elif command in (NodeCommand.JOG_EXTEND, NodeCommand.JOG_RETRACT):
            sign = 1.0 if command == NodeCommand.JOG_EXTEND else -1.0
            offset = self.V_hi if sign > 0 else self.V_low
            self._jog = _Held(VALVE_CLOSED + sign * (offset + JOG_DELTA), tick)
            self.last_command_tick = tick
        elif command == NodeCommand.SET_BUFFER:
            self.buffer_samples = argument
            self._buffer = {}

    def set_lockdown(self, active: bool) -> None:
        """Enter (dropping every held valve command and reference) or leave lock-down."""
        self.lockdown = active
        if active:
            self._valve_cmd = self._reference = None
            self._buffer = {}

    def encoder(self, x: float, tick: int, glitches: Iterable[EncoderGlitch] = ()) -> int:
        """Encoder count at true position ``x`` (m) in sample ``tick``, with its faults.

        Also notes whether the piston crossed the index mark since the last reading.
        """
        self.index_pulse = (x - INDEX_POSITION) * (self._x_prev - INDEX_POSITION) <= 0.0
        self._x_prev = x
        raw = int(round(x / twin_module.ENCODER_STEP))
        if self._zero_request:
            self.encoder_offset, self._zero_request = -raw, False
        jump = sum(g.counts for g in glitches if g.node == self.node and g.tick <= tick < g.tick + g.samples)
        return raw + self.encoder_offset + jump

    def report(self, tick: int, counts: int, rx_errors: int) -> Frame:
        """The ``Position`` frame of sample ``tick`` for an encoder reading ``counts``."""
        self.position = counts * twin_module.ENCODER_STEP
        violation = False
        if self.armed and self._broadcasts_since_arm > 0:
            if self.mode == Mode.REFERENCE and self.buffer_samples:
                violation = self._reference is not None and tick not in self._buffer
            else:
                violation = self._updates == 0
        if violation:
            self.counters["timing_violations"] += 1
        self.timing_violation = violation
        self._updates = 0
        if self.armed:
            self._broadcasts_since_arm += 1
        return Frame("Position", self.node, {
            "position": self.position,
            "valve_voltage": self.valve,
            "tick": tick % TICK_MODULUS,
            "armed": int(self.armed),
            "lockdown": int(self.lockdown),
            "timing_violation": int(violation),
            "watchdog_trip": int(self.tripped),
            "estop": int(self.estop),
            "index_pulse": int(self.index_pulse),
            "mode": int(self.mode),
            "rx_errors": rx_errors % 256,
        })

    def _fresh(self, held: _Held | None, tick: int) -> bool:
        return held is not None and tick - held.tick <= HOLD_SAMPLES - 1

    def decide(self, tick: int) -> float:
        """Valve voltage (V, DAC-quantised) for the sample [t_tick, t_tick+1)."""
        tripped = False
        if self.estop or not self.armed:
            valve = VALVE_CLOSED
        elif self._fresh(self._jog, tick):
            valve = self._jog.value
        elif self.lockdown:
            valve = VALVE_CLOSED
        elif self.mode == Mode.VALVE:
            if self._fresh(self._valve_cmd, tick):
                valve = self._valve_cmd.value
            else:
                valve, tripped = VALVE_CLOSED, self._valve_cmd is not None
        else:
            valve, tripped = self._onboard(tick)
        if tripped and not self.tripped:
            self.counters["watchdog_trips"] += 1
        self.tripped = tripped
        self.valve = dac_voltage(valve)
        return self.valve

    def _preview(self, tick: int) -> list[float]:
        """The onboard controller's reference preview: the reference of this sample, then the
        buffered ones of the samples after it (a missing one holds the one before); one
        sample for a controller that names no ``preview``."""
        preview = [self._reference.value]
        for k in range(tick + 1, tick + getattr(self.controller, "preview", 1)):
            preview.append(self._buffer.get(k, preview[-1]))
        return preview

    def _onboard(self, tick: int) -> tuple[float, bool]:
        """Reference mode: the SLMC on the buffered or latest reference."""
        if self.buffer_samples:
            if tick in self._buffer:  # a buffered reference counts as arriving when due
                self._reference = _Held(self._buffer.pop(tick), tick)
                self.last_command_tick = tick
            for old in [k for k in self._buffer if k < tick]:
                del self._buffer[old]
        if not self._fresh(self._reference, tick):
            return VALVE_CLOSED, self._reference is not None
        y, glitch = self.guard(self.position)
        if glitch:
            self.counters["glitches"] += 1
        try:
            return self.controller.step(tick * SAMPLE_TIME, y, self._preview(tick)), False
        except ControllerError:
            self.counters["controller_errors"] += 1
            return VALVE_CLOSED, False


@dataclass
class RigHistory:
    """What the twin did, sample by sample (in the twin's timeline).

    Attributes
    ----------
    t : list of float
        Sample times t_k, s.
    x : list of ndarray, shape (n,)
        True positions at t_k, m.
    valve : list of ndarray, shape (n,)
        Valve voltages held over [t_k, t_k+1), V.
    last_command : list of ndarray, shape (n,)
        Sample in which the last valve/reference/jog command of each node arrived (a
        buffered reference: the sample it was due; -1: none).
    lockdown : list of bool
        Lock-down active over the sample.
    """

    t: list = field(default_factory=list)
    x: list = field(default_factory=list)
    valve: list = field(default_factory=list)
    last_command: list = field(default_factory=list)
    lockdown: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """The history as arrays: t (N,), x (N, n), valve (N, n), last_command (N, n), lockdown (N,)."""
        return {name: np.asarray(getattr(self, name)) for name in ("t", "x", "valve", "last_command", "lockdown")}


class TwinRig:
    """The master node and its slaves on the digital twin (module docstring).

    Parameters
    ----------
    params : Parameters, str or None
        Parameter set of the twin and the onboard controllers (None: ``"thesis"``).
    cylinders : int
        3 for the platform (shared supply line), 1 for a single actuator (master only).
    silent : sequence of int
        Slave nodes that never answer the probe (dead nodes): not connected, valves closed.
    glitches : sequence of EncoderGlitch
        Encoder faults to inject.
    x0 : float or sequence of float
        Initial positions at rest, m.
    onboard : str, Path or None
        Directory of a built double-precision generated SLMC (``msplab codegen slmc --out
        DIR --build``): every node's reference-mode controller is that compiled C with its
        cylinder's gains; or of a built onboard MPC set (``msplab codegen onboard-mpc``,
        :mod:`msplab.codegen.onboard_mpc`: needs the reference buffer). None: the Python SLMC.
    **twin_options
        Passed to :func:`msplab.twin.platform` / :func:`msplab.twin.single`.

    Attributes
    ----------
    tick : int
        Current sample (-1 before the first ``begin_tick``).
    present : tuple of int
        Nodes that answered the master's probe.
    history : RigHistory
    counters : collections.Counter
        ``unroutable`` (frames for absent nodes), ``rx_errors`` (set by the runner), ``lockdowns``.
    """

    def __init__(
        self,
        params: Parameters | str | None = None,
        cylinders: int = 3,
        silent: Sequence[int] = (),
        glitches: Sequence[EncoderGlitch] = (),
        x0: float | Sequence[float] = 0.6,
        onboard: str | Path | None = None,
        **twin_options,
    ) -> None:
        params = resolve(params)
        if cylinders not in (1, 3):
            raise ValueError(f"TwinRig cylinders = {cylinders!r}: allowed 1 (single actuator) or 3 (platform)")
        bad = [n for n in silent if n not in NODES[1:cylinders]]
        if bad:
            raise ValueError(f"TwinRig silent = {list(silent)}: only slave nodes {list(NODES[1:cylinders])} can be silent")
        self.params = params
        self.plant = twin_module.platform(params, **twin_options) if cylinders == 3 else twin_module.single(params, **twin_options)
        self.plant.reset(x0)
        self.nodes = []
        for i in range(cylinders):
            control = params.cylinders[i] if cylinders == 3 else params.control
            slmc = SLMC.from_params(params, cylinder=i if cylinders == 3 else None)
            if onboard is not None:
                slmc = onboard_controller(onboard, params, i if cylinders == 3 else None, slmc.settings)
            self.nodes.append(NodeFirmware(NODES[i], slmc, control.V_hi, control.V_low))
        self.glitches = tuple(glitches)
        self.counters: Counter = Counter()
        self.history = RigHistory()
        self.tick = -1
        self._integrated = False  # end_tick has integrated the current sample
        self._before: np.ndarray | None = None  # the twin's state at the start of the integrated sample
        self.present = self.probe(silent)
        self._attitude = None
        if len(self.present) == 3:
            from msplab.platform.platform_controller import PlatformController

            self._attitude = PlatformController.from_params(params)
        self.lockdown = False

    def probe(self, silent: Sequence[int] = ()) -> tuple[int, ...]:
        """The master's probe: the nodes that answer (the master itself and live slaves)."""
        return tuple(node.node for node in self.nodes if node.node not in silent)

    def node_list(self) -> Frame:
        """The ``NodeList`` frame the master sends the PC."""
        mask = sum(1 << (n - 1) for n in self.present)
        return Frame("NodeList", None, {"present_mask": mask, "firmware": FIRMWARE_VERSION})

    def deliver(self, frame: Frame) -> list[Frame]:
        """Route one PC frame (arrived in the current sample); returns any immediate replies."""
        if frame.name == "Probe":
            return [self.node_list()]
        if frame.name in ("TwinClock", "TwinClockAck", "NodeList", "Position", "LockDown"):
            return []
        if frame.node is None:
            for node in self._live():
                node.handle(frame, self.tick)
            if frame.name == "EmergencyStop" and self._integrated:
                self._close_integrated_sample()
        elif frame.node in self.present:
            self.nodes[frame.node - 1].handle(frame, self.tick)
        else:
            self.counters["unroutable"] += 1
        return []

    def _live(self) -> list[NodeFirmware]:
        return [node for node in self.nodes if node.node in self.present]

    def begin_tick(self) -> list[Frame]:
        """Start the next sample: lock-down check and the nodes' ``Position`` frames."""
        self.tick += 1
        self._integrated = False
        x = self.plant.state[0 : 4 * self.plant.n : 4]
        frames = []
        counts = {}
        for node in self._live():
            counts[node.node] = node.encoder(float(x[node.node - 1]), self.tick, self.glitches)
        if self._attitude is not None:
            frames += self._lockdown_check(np.array([counts[n] for n in NODES]) * twin_module.ENCODER_STEP)
        for node in self._live():
            rx = self.counters["rx_errors"] if node.node == MASTER else 0
            frames.append(node.report(self.tick, counts[node.node], rx))
        return frames

    def _lockdown_check(self, strokes: np.ndarray) -> list[Frame]:
        shown = self._attitude.attitude(strokes)
        limit = self._attitude.lockdown
        outside = not (abs(shown[1]) <= limit and abs(shown[2]) <= limit)
        if outside == self.lockdown:
            return []
        self.lockdown = outside
        if outside:
            self.counters["lockdowns"] += 1
        for node in self.nodes:
            node.set_lockdown(outside)
        return [Frame("LockDown", None, {"active": int(outside)})]

    def end_tick(self) -> None:
        """Close the command window: decide every valve and integrate the twin one sample."""
        valves = np.full(self.plant.n, VALVE_CLOSED)
        for node in self._live():
            valves[node.node - 1] = node.decide(self.tick)
        self.history.t.append(self.tick * SAMPLE_TIME)
        self.history.x.append(self.plant.state[0 : 4 * self.plant.n : 4])
        self.history.valve.append(valves.copy())
        self.history.last_command.append(np.array([n.last_command_tick for n in self.nodes]))
        self.history.lockdown.append(self.lockdown)
        self._before = self.plant.state
        self.plant.step(valves)
        self._integrated = True

    def _close_integrated_sample(self) -> None:
        """An ``EmergencyStop`` after :meth:`end_tick` (a real-time node integrates the sample
        ahead, at the end of the command window): the node closes its valve on receipt, so the
        sample is integrated again from its start with the e-stopped valves closed."""
        valves = self.history.valve[-1].copy()
        for node in self._live():
            if node.estop:
                node.valve = valves[node.node - 1] = VALVE_CLOSED
        if np.array_equal(valves, self.history.valve[-1]):
            return
        self.history.valve[-1] = valves
        self.plant.reset(self._before)
        self.plant.step(valves)

