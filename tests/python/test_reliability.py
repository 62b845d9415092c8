"""Issue 7 from fmpy, where test_fmu_sequences.py / test_fmu_slave.py leave gaps:

* the call-sequence table for the co-simulation functions that file does not call
  (string access, the FMU-state functions other than get/serialize, the remaining status
  getters, directional and input derivatives), in every state the FMU can reach; the
  expected cells are written from FMI 2.0.4 §4.2.4, not from the FMU;
* (`stepCanceled` is unreachable: fmi2DoStep is synchronous, never fmi2Pending, so
  fmi2CancelStep is refused in every state — test_fmu_sequences.py checks that);
* a foreign or freed FMU-state handle is refused;
* eight FMU2Slave instances stepped from eight Python threads in lock step (ctypes
  releases the GIL during the calls, so they overlap) give the same bits as sequential runs.
"""

import ctypes
import threading

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error, fmi2FMUstate

from test_fmu_sequences import ALL, READ, SET, drive, unpacked  # noqa: F401 (fixture)

STATE = ALL  # every FMU-state function: any state but fatal
ALLOWED = {
    "fmi2GetString": READ,
    "fmi2SetString": SET,
    "fmi2SetFMUstate": STATE,
    "fmi2FreeFMUstate": STATE,
    "fmi2SerializedFMUstateSize": STATE,
    "fmi2DeSerializeFMUstate": STATE,
    # The FMU provides no Integer/String status; co-simulation's status kinds are
    # restricted to stepComplete/stepFailed/terminated, and then the kind is refused.
    "fmi2GetIntegerStatus": [],
    "fmi2GetStringStatus": [],
    # providesDirectionalDerivative = false, canInterpolateInputs = false.
    "fmi2GetDirectionalDerivative": [],
    "fmi2SetRealInputDerivatives": [],
}


def _own_state(s):
    """A snapshot taken in the current state (allowed in every state but fatal)."""
    return s.getFMUstate()


def _deserialize(s, blob):
    return s.deSerializeFMUstate(blob)


def _size(s):
    size = ctypes.c_size_t()
    s.fmi2SerializedFMUstateSize(s.component, _own_state(s), ctypes.byref(size))
    assert size.value > 0


CALLS = {
    "fmi2GetString": lambda s, vr, blob: s.getString([]),
    "fmi2SetString": lambda s, vr, blob: s.setString([], []),
    "fmi2SetFMUstate": lambda s, vr, blob: s.setFMUstate(_own_state(s)),
    "fmi2FreeFMUstate": lambda s, vr, blob: s.freeFMUstate(_own_state(s)),
    "fmi2SerializedFMUstateSize": lambda s, vr, blob: _size(s),
    "fmi2DeSerializeFMUstate": lambda s, vr, blob: _deserialize(s, blob),
    "fmi2GetIntegerStatus": lambda s, vr, blob: s.getIntegerStatus(0),
    "fmi2GetStringStatus": lambda s, vr, blob: s.getStringStatus(1),
    "fmi2GetDirectionalDerivative": lambda s, vr, blob: s.getDirectionalDerivative(
        [vr["DG1.V"]], [vr["DG1.load.I"]], [1.0]),
    "fmi2SetRealInputDerivatives": lambda s, vr, blob: s.setRealInputDerivatives(
        [vr["DG1.load.I"]], [1], [0.0]),
}


@pytest.fixture(scope="module")
def blob(unpacked):
    """Serialized bytes of a state of another instance (taken in stepComplete)."""
    s, _, _ = drive(unpacked, "stepComplete")
    data = bytes(s.serializeFMUstate(s.getFMUstate()))
    s.freeInstance()
    return data


@pytest.mark.parametrize("phase", ALL)
@pytest.mark.parametrize("function", sorted(CALLS))
def test_remaining_calls_in_every_state(unpacked, blob, phase, function):
    s, log, vr = drive(unpacked, phase)
    before = len(log.records)
    if phase in ALLOWED[function]:
        CALLS[function](s, vr, blob)
        new = log.records[before:]
        assert not [r for r in new if r[0] == fmi2Error], log.text()
    else:
        with pytest.raises(FMICallException) as e:
            CALLS[function](s, vr, blob)
        assert e.value.status == fmi2Error, (function, phase)
        assert function in log.text(), log.text()
    s.freeInstance()


def test_a_freed_or_foreign_state_handle_is_refused(unpacked):
    s, log, _ = drive(unpacked, "stepComplete")
    other, other_log, _ = drive(unpacked, "stepComplete")
    state = s.getFMUstate()
    foreign = other.getFMUstate()
    with pytest.raises(FMICallException):
        s.setFMUstate(foreign)
    # fmpy's printf proxy is process-global: the line may reach either Logged.
    text = log.text() + other_log.text()
    assert "fmi2SetFMUstate" in text and "unknown FMU state handle" in text, text
    s.reset()
    stale = fmi2FMUstate(state.value)
    s.freeFMUstate(state)
    with pytest.raises(FMICallException):
        s.setFMUstate(stale)
    other.freeInstance()
    s.freeInstance()


def _run(unpacked, i, steps, barrier=None):
    """Profile i: DG(i mod 4 + 1)'s current load steps to 1 + i A at step 5 + 3 i."""
    s, _, vr = drive(unpacked, "stepComplete")
    reals = [v.valueReference for v in unpacked[0].modelVariables if v.type == "Real"]
    rows = []
    for k in range(steps):
        if barrier is not None:
            barrier.wait()
        if k == 5 + 3 * i:
            s.setReal([vr[f"DG{i % 4 + 1}.load.I"]], [1.0 + i])
        s.doStep(k * 1e-3, 1e-3)
        rows.append(s.getReal(reals))
    s.freeInstance()
    return np.array(rows)


def test_eight_threads_in_lock_step_equal_sequential_runs(unpacked):
    steps = 60
    sequential = [_run(unpacked, i, steps) for i in range(8)]
    assert all(sequential[i].tobytes() != sequential[0].tobytes() for i in range(1, 8))
    barrier = threading.Barrier(8)
    results = [None] * 8
    errors = []

    def work(i):
        try:
            results[i] = _run(unpacked, i, steps, barrier)
        except Exception as e:  # pragma: no cover - reported below
            errors.append((i, e))
            barrier.abort()

    threads = [threading.Thread(target=work, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    for i in range(8):
        assert results[i].tobytes() == sequential[i].tobytes(), f"thread {i}"
