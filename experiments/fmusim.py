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
from fmpy.fmi2 import FMU2Slave


@dataclasses.dataclass
class Event:
    """Set `values` (name -> value) at time `t` (s), before the step that starts at `t`."""

    t: float
    values: dict
    label: str = ""


class Fmu:
    """One extracted FMU and its variable table (name -> (value reference, type))."""

    def __init__(self, path: pathlib.Path):
        self.path = pathlib.Path(path)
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
        slave.instantiate()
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
) -> dict:
    """Run from 0 to `t_end` with step `h`; return {'t': array, name: array} at every step
    (Real variables as floats, Integer ones such as `<DG>.limit` as integers)."""
    record = list(record)
    ints = [n for n in record if fmu.vars[n].type == "Integer"]
    reals = [n for n in record if fmu.vars[n].type != "Integer"]
    slave = fmu.instantiate()
    try:
        slave.setupExperiment(startTime=0.0, stopTime=t_end + h)
        for name, value in (start or {}).items():
            _set(slave, fmu.vars[name], value)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        events = sorted(events, key=lambda e: e.t)
        steps = int(round(t_end / h))
        out_vrs = [fmu.vars[n].valueReference for n in reals]
        int_vrs = [fmu.vars[n].valueReference for n in ints]
        data = np.empty((steps + 1, len(reals)))
        idata = np.zeros((steps + 1, len(ints)), dtype=np.int64)
        data[0] = slave.getReal(out_vrs)
        if ints:
            idata[0] = slave.getInteger(int_vrs)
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
            slave.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            data[k + 1] = slave.getReal(out_vrs)
            if ints:
                idata[k + 1] = slave.getInteger(int_vrs)
        slave.terminate()
    finally:
        slave.freeInstance()
    result = {"t": np.arange(steps + 1) * h}
    for i, name in enumerate(reals):
        result[name] = data[:, i]
    for i, name in enumerate(ints):
        result[name] = idata[:, i]
    return result
