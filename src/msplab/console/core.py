"""The operator console's logic (the thesis's GUI, figs. 4.8 and 4.9), independent of any page.

A :class:`Console` connects to a backend (the twin node on a virtual bus in real time, or a
CAN bus), and a worker thread serves the 100 Hz link: each sample it reads the nodes'
positions and status and, while armed, sends the command of the present state:

``hold``
    reference-position mode, the nodes' onboard SLMC holds the initial strokes
    (:meth:`Console.set_initial`; at arming, the strokes where the platform stands);
``tracking``
    reference-position mode along the chosen reference (:meth:`Console.reference_file`, or
    :meth:`Console.reference_sine`: a heave sine with bias, amplitude and frequency), from
    its first sample on (:meth:`Console.engage`; the platform must stand within
    :data:`ENGAGE_TOLERANCE` of the reference's start);
``valve``
    valve-voltage mode: the raw voltages of :meth:`Console.raw_valve` (closed, 5 V, for the
    others; :meth:`Console.zero_valves` closes all).

:meth:`Console.emergency_stop` sends the bus's ``EmergencyStop`` from the calling thread at
once, without waiting for the worker or any lock (every node closes its valve and latches
until re-armed), and again from the worker each sample until every node reports it. Every
command is appended to the history file as one JSON line (time, action, arguments, result).
The running RMS per cylinder is that of (reference - stroke) over the last
:data:`RMS_WINDOW` s while holding or tracking.
"""

from __future__ import annotations

import inspect
import json
import math
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from msplab.hardware.can_platform import BusConfig, CanPlatform
from msplab.hardware.firmware import SAMPLE_TIME, TwinRig
from msplab.hardware.interface import Command, CommandError, HardwareError, Mode, PlatformInterface
from msplab.hardware.node import TwinNode
from msplab.models import kinematics
from msplab.models.parameters import Parameters, resolve
from msplab.platform.metrics import running_rms
from msplab.platform.ship_io import read_reference

RMS_WINDOW = 5.0
"""Window of the running RMS, s."""
ENGAGE_TOLERANCE = 0.05
"""Largest distance of any stroke from the reference's first sample when tracking is engaged, m."""
SINE_SECONDS = 600.0
"""Length of a heave-sine reference, s."""
MAX_SINE_FREQUENCY = 2.0
"""Highest heave-sine frequency taken, Hz."""
READ_TIMEOUT = 0.02
"""How long the worker waits for a sample's positions, s."""
BACKENDS = ("twin", "can")
"""``twin``: the twin node in real time on a virtual bus (this process); ``can``: a python-can bus."""


class ConsoleError(ValueError):
    """An operator command that cannot be carried out now; the message says why and what to do."""


class Console:
    """The console's state and commands (module docs).

    Parameters
    ----------
    params : Parameters, str or None
        Parameter set of the nodes' control variables (and of the twin).
    history : str, Path or None
        Command history file (JSON lines, appended).
    """

    def __init__(self, params: Parameters | str | None = None, history: str | Path | None = None) -> None:
        self.params = resolve(params)
        self.history = Path(history) if history else None
        self.interface: PlatformInterface | None = None
        self._node: TwinNode | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._park = threading.Event()  # set: the worker stops reading (activate's probe reads the link)
        self._parked = threading.Event()
        self._worker: threading.Thread | None = None
        self.backend: str | None = None
        self.state = "disconnected"
        self.armed = False
        self.estopped = False
        self.initial: np.ndarray | None = None
        self.reference: np.ndarray | None = None
        self.reference_name = ""
        self.valves = np.full(3, 5.0)
        self.k = 0
        self.error = ""
        self.strokes = np.full(3, math.nan)
        self.status: tuple = ()
        self.target = np.full(3, math.nan)
        self._errors: deque = deque(maxlen=int(round(RMS_WINDOW / SAMPLE_TIME)))
        self.samples = 0

    # --- commands -------------------------------------------------------------------------

    def _log(self, action: str, args: dict, error: str | None) -> None:
        if self.history is None:
            return
        entry = {"time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime()) + f".{int(time.time() * 1000) % 1000:03d}Z",
                 "action": action, "args": args, "ok": error is None}
        if error is not None:
            entry["error"] = error
        with self.history.open("a") as f:
            f.write(json.dumps(entry) + "\n")

    def command(self, action: str, **args: Any) -> dict:
        """Carry out ``action`` (a method name of :data:`ACTIONS`) with ``args``; log it.

        Raises
        ------
        ConsoleError
            For an unknown action, bad arguments, or one the present state does not allow.
        """
        if action not in ACTIONS:
            self._log(action, args, "unknown action")
            raise ConsoleError(f"unknown action {action!r}; allowed: {', '.join(ACTIONS)}")
        method = getattr(self, action)
        try:
            inspect.signature(method).bind(**args)
        except TypeError as err:
            self._log(action, args, str(err))
            raise ConsoleError(f"{action}: {err}; arguments: {list(inspect.signature(method).parameters)}") from None
        try:
            method(**args)
        except (ConsoleError, CommandError, HardwareError, ValueError, OSError) as err:
            self._log(action, args, str(err))
            raise ConsoleError(f"{action}: {err}") from None
        self._log(action, args, None)
        return self.snapshot()

    def connect(self, backend: str = "twin", interface: str = "virtual", channel: str = "msplab-console") -> None:
        """Connect to ``backend`` (:data:`BACKENDS`); ``interface`` and ``channel`` name the python-can bus."""
        if self.interface is not None:
            raise ConsoleError(f"already connected ({self.backend}); disconnect first")
        if backend not in BACKENDS:
            raise ConsoleError(f"backend {backend!r}; allowed: {', '.join(BACKENDS)}")
        config = BusConfig("virtual" if backend == "twin" else interface, channel)
        if backend == "twin":
            self._node = TwinNode(config, TwinRig(self.params), clock="realtime").start()
        self.interface = CanPlatform(config, self.params, mode=Mode.REFERENCE)
        self.backend, self.state, self.error = backend, "connected", ""
        self._stop.clear()
        self._worker = threading.Thread(target=self._serve, name="msplab-console", daemon=True)
        self._worker.start()

    def disconnect(self) -> None:
        """Disarm (if armed), stop the worker, close the bus (and the twin node)."""
        self._need_connection()
        if self.armed:
            self.disarm()
        self._stop.set()
        if self._worker is not None:
            self._worker.join(timeout=2.0)
        self.interface.close()
        if self._node is not None:
            self._node.stop()
        self.interface = self._node = self._worker = None
        self.state, self.backend = "disconnected", None

    def arm(self) -> None:
        """Probe and arm the nodes (clears an emergency stop); hold where the platform stands."""
        self._need_connection()
        if not np.all(np.isfinite(self.strokes)):
            raise ConsoleError("no positions from the nodes yet: is the backend up?")
        self._park.set()  # outside the lock: the worker parks between samples
        try:
            if not self._parked.wait(1.0):
                raise ConsoleError(f"the link worker did not pause ({self.error or 'no reason known'})")
            with self._lock:
                self.interface.mode = Mode.REFERENCE
                self.interface.activate()
        finally:
            self._park.clear()
        with self._lock:
            self.initial = self.strokes.copy() if self.initial is None else self.initial
            self.armed, self.estopped, self.state, self.k = True, False, "hold", 0
            self._errors.clear()

    def disarm(self) -> None:
        """Disarm the nodes (valves closed)."""
        self._need_connection()
        with self._lock:
            self.interface.deactivate()
            self.armed, self.state = False, "connected"

    def set_initial(self, strokes: list[float]) -> None:
        """Strokes to hold (m, three values in the stroke) while not tracking; armed, the platform
        goes there at once (from tracking or valve mode too)."""
        s = np.asarray(strokes, float)
        stroke = self.params.actuator.stroke
        if s.shape != (3,) or not np.all(np.isfinite(s)) or np.any(s < 0) or np.any(s > stroke):
            raise ConsoleError(f"initial strokes {strokes!r}: three numbers in [0, {stroke:g}] m")
        try:  # the pose they make must lie inside the lock-down
            kinematics.forward(*s[:, None], geometry=self.params.geometry)
        except kinematics.WorkspaceError as err:
            raise ConsoleError(f"initial strokes {strokes!r}: {err}") from None
        with self._lock:
            self.initial = s
            if self.armed and self.state in ("tracking", "valve"):  # back to holding, at these strokes
                self._reference_mode()
                self.state = "hold"

    def reference_file(self, path: str) -> None:
        """Take a platform reference CSV (``msplab ship prepare``) as the tracking reference."""
        ref = read_reference(path)
        self._set_reference(ref.strokes, f"file {path}")

    def reference_sine(self, bias: float, amplitude: float, frequency: float) -> None:
        """Heave sine ``bias + amplitude sin(2 pi frequency t)`` (m, m, Hz), pitch and roll 0."""
        values = {"bias": bias, "amplitude": amplitude, "frequency": frequency}
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values.values()):
            raise ConsoleError(f"heave sine {values}: finite numbers")
        if amplitude < 0 or not 0 < frequency <= MAX_SINE_FREQUENCY:
            raise ConsoleError(f"heave sine: amplitude {amplitude!r} m must be >= 0, frequency {frequency!r} Hz in "
                               f"(0, {MAX_SINE_FREQUENCY:g}]")
        t = np.arange(int(round(SINE_SECONDS / SAMPLE_TIME))) * SAMPLE_TIME
        heave = bias + amplitude * np.sin(2 * math.pi * frequency * t)
        try:
            strokes = np.column_stack(kinematics.inverse(heave, 0.0 * t, 0.0 * t, self.params.geometry))
            kinematics.check_strokes(*strokes.T)
        except kinematics.WorkspaceError as err:
            raise ConsoleError(f"heave sine {values}: {err}") from None
        self._set_reference(strokes, f"heave sine {bias:g} + {amplitude:g} sin(2 pi {frequency:g} t) m")

    def _set_reference(self, strokes: np.ndarray, name: str) -> None:
        with self._lock:
            if self.state == "tracking":
                raise ConsoleError("tracking is engaged: disengage before changing the reference")
            self.reference, self.reference_name = strokes, name

    def engage(self) -> None:
        """Start tracking the reference from its first sample."""
        with self._lock:
            if not self.armed or self.state not in ("hold", "valve"):
                raise ConsoleError(f"engage needs an armed platform (state {self.state!r}); arm first")
            if self.reference is None:
                raise ConsoleError("no reference chosen: give a reference file or a heave sine")
            off = float(np.max(np.abs(self.strokes - self.reference[0])))
            if off > ENGAGE_TOLERANCE:
                raise ConsoleError(
                    f"the platform stands {1e3 * off:.0f} mm from the reference's start (allowed "
                    f"{1e3 * ENGAGE_TOLERANCE:.0f} mm): set the initial strokes to "
                    f"{[round(float(x), 4) for x in self.reference[0]]} and wait"
                )
            self._reference_mode()
            self.k, self.state = 0, "tracking"
            self._errors.clear()

    def disengage(self) -> None:
        """Stop tracking; hold where the reference was."""
        with self._lock:
            if self.state != "tracking":
                raise ConsoleError(f"not tracking (state {self.state!r})")
            self.initial = self.target.copy()
            self.state = "hold"

    def control(self, node: int, phi: float | None = None, V_hi: float | None = None, V_low: float | None = None) -> None:
        """Send node ``node`` new control variables: boundary layer phi (m/s^2), valve offsets V_hi, V_low (V)."""
        self._need_armed()
        changes = {k: v for k, v in (("phi", phi), ("V_hi", V_hi), ("V_low", V_low)) if v is not None}
        if not changes:
            raise ConsoleError("control: give phi, V_hi or V_low")
        with self._lock:
            self.interface.send_control(int(node), **changes)

    def zero_encoders(self) -> None:
        """Zero every node's encoder at its present position, with the nodes disarmed (armed, their
        SLMC would drive to the old strokes in the new count); the next arm holds where it stands."""
        self._need_connection()
        if self.armed:
            raise ConsoleError("disarm before zeroing the encoders (valves closed, platform at rest)")
        with self._lock:
            for c in self.interface.cylinders:
                self.interface.zero_encoder(c)
            self.initial = None

    def raw_valve(self, node: int, voltage: float) -> None:
        """Valve-voltage mode: ``voltage`` (V, [0, 10]) on node ``node``'s valve, the others closed."""
        self._need_armed()
        if node not in self.interface.cylinders:
            raise ConsoleError(f"node {node!r}; allowed {list(self.interface.cylinders)}")
        if not (isinstance(voltage, (int, float)) and 0.0 <= voltage <= 10.0):
            raise ConsoleError(f"valve voltage {voltage!r}: must be in [0, 10] V (5 V closed)")
        with self._lock:
            if self.interface.mode != Mode.VALVE:
                self.interface.set_mode(Mode.VALVE)
            self.valves = np.full(3, 5.0)
            self.valves[self.interface.cylinders.index(node)] = float(voltage)
            self.state = "valve"

    def zero_valves(self) -> None:
        """Valve-voltage mode with every valve closed (5 V)."""
        self._need_armed()
        with self._lock:
            if self.interface.mode != Mode.VALVE:
                self.interface.set_mode(Mode.VALVE)
            self.valves = np.full(3, 5.0)
            self.state = "valve"

    def emergency_stop(self) -> None:
        """Close every valve now (module docs): no lock, no wait; works in any state."""
        self.estopped = True
        interface = self.interface
        if interface is not None:
            interface.emergency_stop()
        self.armed, self.state = False, "estop" if interface is not None else self.state

    # --- worker ---------------------------------------------------------------------------

    def _need_connection(self) -> None:
        if self.interface is None:
            raise ConsoleError("not connected: connect to a backend first")

    def _need_armed(self) -> None:
        self._need_connection()
        if not self.armed:
            raise ConsoleError(f"the platform is not armed (state {self.state!r}): arm first")

    def _reference_mode(self) -> None:
        if self.interface.mode != Mode.REFERENCE:
            self.interface.set_mode(Mode.REFERENCE)

    def _serve(self) -> None:
        try:
            while not self._stop.is_set():
                if self._park.is_set():
                    self._parked.set()
                    time.sleep(SAMPLE_TIME / 10)
                    continue
                self._parked.clear()
                m = self.interface.read(READ_TIMEOUT)
                with self._lock:
                    self.strokes, self.status = m.strokes.copy(), m.status
                    self.samples += 1
                    if self.estopped:
                        if not all(s is not None and s.estop for s in m.status):
                            self.interface.emergency_stop()
                        continue
                    if self.armed:
                        self._command(m)
        except Exception as err:  # shown on the page; the e-stop does not need the worker
            self.error = f"worker stopped: {type(err).__name__}: {err}"

    def _command(self, m) -> None:
        if self.state == "valve":
            self.interface.write(Command(valve=self.valves.copy()))
            return
        if self.state == "tracking":
            self.target = self.reference[min(self.k, len(self.reference) - 1)]
            self.k += 1
            if self.k >= len(self.reference):
                self.initial, self.state = self.target.copy(), "hold"
        else:
            self.target = self.initial
        self.interface.write(Command(reference=self.target[None, :]))
        if np.all(np.isfinite(m.strokes)):
            self._errors.append((self.target - m.strokes) * 1e3)

    def running_rms(self) -> list[float | None]:
        """Per cylinder, the RMS of (reference - stroke) over the last :data:`RMS_WINDOW` s, mm (None: no samples)."""
        with self._lock:
            if not self._errors:
                return [None] * 3
            e = np.array(self._errors)
        rms = running_rms(e, RMS_WINDOW)[-1]
        return [None if not math.isfinite(x) else float(x) for x in rms]

    def snapshot(self) -> dict:
        """Everything the page shows (JSON-ready)."""
        rms = self.running_rms()
        with self._lock:
            nodes = []
            for i, s in enumerate(self.status):
                nodes.append(None if s is None else {
                    "node": s.node, "stroke_m": float(self.strokes[i]), "armed": s.armed, "estop": s.estop,
                    "lockdown": s.lockdown, "watchdog_trip": s.watchdog_trip, "timing_violation": s.timing_violation,
                    "mode": "reference" if s.mode == Mode.REFERENCE else "valve", "valve_V": s.valve,
                    "reference_m": None if not math.isfinite(self.target[i]) else float(self.target[i]),
                    "rms_mm": rms[i],
                })
            return {
                "backend": self.backend, "state": self.state, "armed": self.armed, "estopped": self.estopped,
                "reference": self.reference_name, "progress_s": self.k * SAMPLE_TIME if self.state == "tracking" else None,
                "reference_s": None if self.reference is None else len(self.reference) * SAMPLE_TIME,
                "initial_m": None if self.initial is None else [float(x) for x in self.initial],
                "nodes": nodes, "samples": self.samples, "error": self.error,
                "control": {str(c): v for c, v in getattr(self.interface, "control", {}).items()},
            }


ACTIONS = (
    "connect", "disconnect", "arm", "disarm", "set_initial", "reference_file", "reference_sine", "engage",
    "disengage", "control", "zero_encoders", "raw_valve", "zero_valves", "emergency_stop",
)
"""Operator commands (:class:`Console` methods; the page's buttons)."""
