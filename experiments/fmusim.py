"""Drive a dcmg FMU call by call with fmpy, as a co-simulation master would.

`Simulation` instantiates the FMU once, applies timed input events at communication-step
boundaries (zero-order hold, as FMU-INTERFACE.md specifies), optionally a per-step noise
source, and records the outputs it is asked for at every step.
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil
import tempfile
from typing import Callable, Iterable

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE


def _ignore(*_args) -> None:
    return None


# fmpy's memory functions with a logger that drops every message (module-level: the C side
# keeps the pointers for the instance's lifetime); no fmpy log proxy is involved
_QUIET_LOGGER = fmi2CallbackLoggerTYPE(_ignore)
QUIET_CALLBACKS = fmi2CallbackFunctions()
QUIET_CALLBACKS.logger = _QUIET_LOGGER
QUIET_CALLBACKS.allocateMemory = defaultCallbacks.allocateMemory
QUIET_CALLBACKS.freeMemory = defaultCallbacks.freeMemory


@dataclasses.dataclass
class Event:
    """Set `values` (name -> value) at time `t` (s), before the step that starts at `t`."""

    t: float
    values: dict
    label: str = ""


class Fmu:
    """One extracted FMU and its variable table (name -> (value reference, type)).
    `quiet`: its instances get a logger that drops the FMU's messages (the campaign's
    thousands of runs; discards still end a run through the status codes), else fmpy's,
    which prints them."""

    def __init__(self, path: pathlib.Path, quiet: bool = False):
        self.path = pathlib.Path(path)
        self.quiet = quiet
        self.md = read_model_description(str(self.path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self._dir = tempfile.mkdtemp(prefix="dcmg-fmu-")
        extract(str(self.path), self._dir)

    def names(self, suffix: str) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.name.endswith(suffix)]

    def close(self):
        shutil.rmtree(self._dir, ignore_errors=True)

    def instantiate(self, name="sim") -> FMU2Slave:
        slave = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self._dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        slave.instantiate(callbacks=QUIET_CALLBACKS if self.quiet else None)
        return slave


def _set(slave: FMU2Slave, var, value):
    vr = [var.valueReference]
    if var.type == "Real":
        slave.setReal(vr, [float(value)])
    elif var.type == "Integer":
        slave.setInteger(vr, [int(value)])
    elif var.type == "Boolean":
        slave.setBoolean(vr, [bool(value)])
    elif var.type == "String":
        slave.setString(vr, [str(value)])
    else:  # pragma: no cover - the FMU has no other types
        raise TypeError(var.type)


CONTROL_MODES = {"dissipativity": 1, "droop": 2}
"""The values of the Integer parameter `control.mode` (FMU-INTERFACE.md)."""


def control_mode(name: str) -> int:
    """The value of `control.mode` that selects control law `name`."""
    try:
        return CONTROL_MODES[name]
    except KeyError:
        raise KeyError(f"control.mode has no law {name!r}: {sorted(CONTROL_MODES)}") from None


def simulate(
    fmu: Fmu,
    t_end: float,
    h: float,
    record: Iterable[str],
    start: dict | None = None,
    events: Iterable[Event] = (),
    noise: Callable[[int, float], dict] | None = None,
    allow_discard: bool = False,
) -> dict:
    """Run from 0 to `t_end` with step `h`; return {'t': array, name: array} at every step
    (Real, Integer and Boolean outputs, as floats). With `allow_discard`, a step the FMU
    discards or fails ends the run there: the arrays stop at the last completed step and
    'ended_at' (s) and 'ended_by' (the error) are set; otherwise 'ended_at' is None."""
    record = list(record)
    ints = [n for n in record if fmu.vars[n].type == "Integer"]
    reals = [n for n in record if fmu.vars[n].type != "Integer"]
    slave = fmu.instantiate()
    ended_at, ended_by = None, None
    try:
        slave.setupExperiment(startTime=0.0, stopTime=t_end + h)
        for name, value in (start or {}).items():
            _set(slave, fmu.vars[name], value)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        events = sorted(events, key=lambda e: e.t)
        steps = int(round(t_end / h))
        readers = {"Real": slave.getReal, "Integer": slave.getInteger, "Boolean": slave.getBoolean}
        groups: dict[str, tuple[list[int], list[int]]] = {}
        for col, n in enumerate(record):
            cols, vrs = groups.setdefault(fmu.vars[n].type, ([], []))
            cols.append(col)
            vrs.append(fmu.vars[n].valueReference)

        def read(row):
            for kind, (cols, vrs) in groups.items():
                data[row, cols] = np.asarray(readers[kind](vrs), dtype=float)

        data = np.empty((steps + 1, len(record)))
        read(0)
        done = steps
        k_event = 0
        for k in range(steps):
            t = k * h
            while k_event < len(events) and events[k_event].t <= t + 1e-12:
                for name, value in events[k_event].values.items():
                    _set(slave, fmu.vars[name], value)
                k_event += 1
            if noise is not None:
                for name, value in noise(k, t).items():
                    _set(slave, fmu.vars[name], value)
            try:
                slave.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            except Exception as exc:  # fmpy raises FMICallException on discard / error
                if not allow_discard:
                    raise
                ended_at, ended_by, done = t, str(exc), k
                break
            read(k + 1)
        if ended_at is None:
            slave.terminate()
    finally:
        slave.freeInstance()
    result = {"t": np.arange(done + 1) * h, "ended_at": ended_at, "ended_by": ended_by}
    for i, name in enumerate(record):
        result[name] = data[: done + 1, i]
    return result
