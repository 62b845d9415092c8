"""The FMU call by call through fmpy's FMU2Slave, as an importer drives it: legal and
illegal sequences, FMU state save/restore and serialization (also into a new process),
bad values with logged reasons, a wrong GUID, and several instances side by side."""

import ctypes
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy import read_model_description, extract
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Error


# every Logged ever made: fmpy's log proxy may still point at one after its test (see
# conftest._fmpy_log_proxy_restored), so none is ever freed
_ALIVE = []


class Logged:
    """Callbacks that collect (status, category, message) of one instance."""

    def __init__(self):
        _ALIVE.append(self)
        self.records = []
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(self.callbacks))  # formats the printf-style message
        except Exception:  # pragma: no cover - older fmpy
            pass

    def _log(self, env, name, status, category, message):
        self.records.append((status, category.decode(), message.decode()))

    def text(self):
        return "\n".join(f"[{c}] {m}" for _, c, m in self.records)


@pytest.fixture(scope="module")
def unpacked(fmu4):
    md = read_model_description(str(fmu4.fmu))
    return md, extract(str(fmu4.fmu))


def new_slave(unpacked, guid=None, log=None):
    md, unzip = unpacked
    slave = FMU2Slave(guid=guid or md.guid, unzipDirectory=unzip,
                      modelIdentifier="dcmg", instanceName="slave")
    log = log or Logged()
    slave.instantiate(callbacks=log.callbacks)
    return slave, log


def vr(unpacked, name):
    md, _ = unpacked
    return next(v.valueReference for v in md.modelVariables if v.name == name)


def started(unpacked, stop=None):
    slave, log = new_slave(unpacked)
    slave.setupExperiment(startTime=0.0, stopTime=stop)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, log


def real_vrs(unpacked):
    md, _ = unpacked
    return [v.valueReference for v in md.modelVariables if v.type == "Real"]


def trajectory(slave, unpacked, t0, steps, h=1e-3):
    vrs = real_vrs(unpacked)
    rows = []
    for k in range(steps):
        if k == steps // 2:
            slave.setReal([vr(unpacked, "DG2.load.I")], [6.5])
        slave.doStep(t0 + k * h, h)
        rows.append(slave.getReal(vrs))
    return np.array(rows)


def test_a_legal_sequence(unpacked):
    slave, log = started(unpacked, stop=1.0)
    x = trajectory(slave, unpacked, 0.0, 20)
    assert np.isfinite(x).all()
    slave.terminate()
    slave.freeInstance()
    assert not [r for r in log.records if r[0] >= fmi2Error], log.text()


@pytest.mark.parametrize("sequence", [
    "doStep before initialization",
    "exit without enter",
    "setup after initialization",
    "enter twice",
    "doStep after terminate",
    "getReal while instantiated",
])
def test_illegal_sequences_raise_and_are_logged(unpacked, sequence):
    slave, log = new_slave(unpacked)
    v = vr(unpacked, "DG1.V")
    calls = {
        "doStep before initialization": [lambda: slave.doStep(0.0, 1e-3)],
        "exit without enter": [lambda: slave.exitInitializationMode()],
        "setup after initialization": [slave.enterInitializationMode, slave.exitInitializationMode,
                                       lambda: slave.setupExperiment(startTime=0.0)],
        "enter twice": [slave.enterInitializationMode, slave.enterInitializationMode],
        "doStep after terminate": [slave.enterInitializationMode, slave.exitInitializationMode,
                                   slave.terminate, lambda: slave.doStep(0.0, 1e-3)],
        "getReal while instantiated": [lambda: slave.getReal([v])],
    }[sequence]
    for call in calls[:-1]:
        call()
    with pytest.raises(FMICallException) as e:
        calls[-1]()
    assert e.value.status == fmi2Error
    assert "illegal call sequence" in log.text(), log.text()
    # The instance is in the error state; reset makes it usable again.
    slave.reset()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.doStep(0.0, 1e-3)
    slave.freeInstance()


@pytest.mark.parametrize("what,action,expect", [
    ("NaN load", lambda s, u: s.setReal([vr(u, "DG1.load.Y")], [float("nan")]), "DG1.load.Y must be finite"),
    ("Inf disturbance", lambda s, u: s.setReal([vr(u, "DG2.w_c")], [float("inf")]), "DG2.w_c must be finite"),
    ("NaN load power", lambda s, u: s.setReal([vr(u, "DG3.load.P")], [float("nan")]), "DG3.load.P must be finite"),
    ("zero step", lambda s, u: s.doStep(0.0, 0.0), "communicationStepSize must be finite and > 0"),
    ("negative step", lambda s, u: s.doStep(0.0, -1e-3), "communicationStepSize must be finite and > 0"),
    ("past the stop time", lambda s, u: s.doStep(0.0, 0.5), "past the declared stop time"),
    ("wrong time", lambda s, u: s.doStep(0.3, 1e-3), "differs from the FMU's time"),
    ("unknown value reference", lambda s, u: s.getReal([123456]), "unknown value reference 123456"),
    ("Boolean read as Real", lambda s, u: s.getReal([vr(u, "layers.local")]), "is a Boolean, not a Real"),
])
def test_bad_values_return_an_error_with_a_named_reason(unpacked, what, action, expect):
    slave, log = started(unpacked, stop=0.1)
    before = slave.getReal(real_vrs(unpacked))
    with pytest.raises(FMICallException) as e:
        action(slave, unpacked)
    assert e.value.status == fmi2Error, what
    assert expect in log.text(), (what, log.text())
    slave.freeInstance()
    # The process survives and a new instance works.
    again, _ = started(unpacked, stop=0.1)
    assert again.getReal(real_vrs(unpacked)) == before
    again.doStep(0.0, 1e-3)
    again.freeInstance()


def test_wrong_guid_is_refused(unpacked):
    log = Logged()
    with pytest.raises(Exception):
        new_slave(unpacked, guid="{12345678-1234-8234-9234-123456789abc}", log=log)
    assert "does not match" in log.text(), log.text()


def test_fmu_state_round_trips_bit_for_bit(unpacked):
    slave, _ = started(unpacked)
    trajectory(slave, unpacked, 0.0, 30)
    state = slave.getFMUstate()
    first = trajectory(slave, unpacked, 0.03, 40)
    slave.setFMUstate(state)
    second = trajectory(slave, unpacked, 0.03, 40)
    assert first.tobytes() == second.tobytes()
    # Serialize, then deserialize into another instance.
    blob = slave.serializeFMUstate(state)
    other, _ = new_slave(unpacked)
    restored = other.deSerializeFMUstate(blob)
    other.setFMUstate(restored)
    third = trajectory(other, unpacked, 0.03, 40)
    assert first.tobytes() == third.tobytes()
    other.freeFMUstate(restored)
    slave.freeFMUstate(state)
    other.freeInstance()
    slave.freeInstance()


def test_serialized_state_restores_in_a_new_process(unpacked, tmp_path):
    slave, _ = started(unpacked)
    trajectory(slave, unpacked, 0.0, 30)
    state = slave.getFMUstate()
    blob = bytes(slave.serializeFMUstate(state))
    expected = trajectory(slave, unpacked, 0.03, 40)
    slave.freeInstance()
    (tmp_path / "state.bin").write_bytes(blob)
    md, unzip = unpacked
    script = textwrap.dedent(f"""
        import numpy as np, sys
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Slave
        md = read_model_description({str(unzip)!r})
        s = FMU2Slave(guid=md.guid, unzipDirectory={str(unzip)!r}, modelIdentifier="dcmg", instanceName="p2")
        s.instantiate()
        st = s.deSerializeFMUstate(open({str(tmp_path / 'state.bin')!r}, "rb").read())
        s.setFMUstate(st)
        vrs = [v.valueReference for v in md.modelVariables if v.type == "Real"]
        load = next(v.valueReference for v in md.modelVariables if v.name == "DG2.load.I")
        rows = []
        for k in range(40):
            if k == 20:
                s.setReal([load], [6.5])
            s.doStep(0.03 + k * 1e-3, 1e-3)
            rows.append(s.getReal(vrs))
        np.save({str(tmp_path / 'rows.npy')!r}, np.array(rows))
    """)
    subprocess.run([sys.executable, "-c", script], check=True)
    assert np.load(tmp_path / "rows.npy").tobytes() == expected.tobytes()


@pytest.mark.parametrize("damage", ["flip a byte", "truncate", "wrong version", "empty"])
def test_damaged_serialized_states_are_refused(unpacked, damage):
    slave, log = started(unpacked)
    slave.doStep(0.0, 1e-3)
    blob = bytearray(slave.serializeFMUstate(slave.getFMUstate()))
    if damage == "flip a byte":
        blob[len(blob) // 2] ^= 0x01
    elif damage == "truncate":
        blob = blob[:-20]
    elif damage == "wrong version":
        blob[8] += 1
    else:
        blob = bytearray()
    with pytest.raises(FMICallException):
        slave.deSerializeFMUstate(bytes(blob))
    assert "fmi2DeSerializeFMUstate: refused" in log.text(), log.text()
    slave.freeInstance()


def test_two_instances_side_by_side(unpacked):
    a, _ = started(unpacked)
    b, _ = started(unpacked)
    load = vr(unpacked, "DG1.load.I")
    b.setReal([load], [9.0])
    xa, xb = [], []
    for k in range(30):
        a.doStep(k * 1e-3, 1e-3)
        b.doStep(k * 1e-3, 1e-3)
        xa.append(a.getReal(real_vrs(unpacked)))
        xb.append(b.getReal(real_vrs(unpacked)))
    a.freeInstance()
    b.freeInstance()
    alone, _ = started(unpacked)
    ya = [(alone.doStep(k * 1e-3, 1e-3), alone.getReal(real_vrs(unpacked)))[1] for k in range(30)]
    alone.freeInstance()
    assert np.array(xa).tobytes() == np.array(ya).tobytes()
    assert np.array(xa).tobytes() != np.array(xb).tobytes()


def test_layer_switches_and_mode_are_reachable(unpacked):
    slave, _ = started(unpacked)
    local = vr(unpacked, "layers.local")
    mode = vr(unpacked, "control.mode")
    assert slave.getBoolean([local]) == [True]
    assert slave.getInteger([mode]) == [1]
    steady = vr(unpacked, "layers.steady_state")
    u = vr(unpacked, "DG1.u")
    with_u_s = slave.getReal([u])[0]
    slave.setBoolean([steady], [False])
    # u depends directly on the layer switches (declared in ModelStructure/Outputs).
    assert slave.getReal([u])[0] != with_u_s
    slave.setBoolean([local], [False])
    slave.setInteger([mode], [2])
    assert slave.getInteger([mode]) == [2]
    slave.doStep(0.0, 1e-3)
    with pytest.raises(FMICallException):
        slave.setInteger([mode], [3])
    slave.freeInstance()


def test_the_binary_never_writes_to_stdout_or_stderr(unpacked, tmp_path):
    """Errors, illegal calls and damaged states in a fresh process with a silent logger:
    whatever reaches stdout/stderr would come from the shared library."""
    md, unzip = unpacked
    script = textwrap.dedent(f"""
        import ctypes
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
        seen = []
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda *a: seen.append(a))
        md = read_model_description({str(unzip)!r})
        s = FMU2Slave(guid=md.guid, unzipDirectory={str(unzip)!r}, modelIdentifier="dcmg", instanceName="quiet")
        s.instantiate(callbacks=cb, loggingOn=True)
        s.setDebugLogging(True, [])
        for call in (lambda: s.doStep(0.0, 1e-3), lambda: s.getReal([999999]),
                     lambda: s.deSerializeFMUstate(b"garbage"), lambda: s.setReal([0], [float("nan")])):
            try:
                call()
            except Exception:
                pass
        s.reset()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.doStep(0.0, 1e-3)
        s.terminate()
        s.freeInstance()
        assert len(seen) >= 4, seen
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == "", (proc.stdout, proc.stderr)


@pytest.mark.parametrize("location", [b"http://example.org/nothing", b"", b"file://otherhost/x"])
def test_unusable_resource_uri_falls_back_to_the_library_location(unpacked, location):
    """The binary finds resources/design.json next to binaries/linux64/dcmg.so (dladdr)."""
    md, unzip = unpacked
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="dcmg", instanceName="fb")
    log = Logged()
    slave.callbacks = log.callbacks
    slave.component = slave.fmi2Instantiate(b"fb", 1, md.guid.encode(), location,
                                            ctypes.byref(log.callbacks), 0, 0)
    assert slave.component, log.text()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.doStep(0.0, 1e-3)
    slave.freeInstance()


def test_signed_loads_and_a_negative_conductance_through_fmpy(unpacked):
    """load.I and load.P < 0 are injections (fmi2OK); load.Y < 0 is stored as 0 with
    fmi2Warning (fmpy does not raise on it) and one logged line per excursion below 0."""
    slave, log = started(unpacked)
    y, i, p = (vr(unpacked, n) for n in ("DG1.load.Y", "DG1.load.I", "DG2.load.P"))
    slave.setReal([i, p], [-0.5, -20.0])
    assert slave.getReal([i, p]) == [-0.5, -20.0]
    profile = [0.2, -0.003, -0.001, -0.002, 0.1, -0.004] + [0.2] * 5
    for k, value in enumerate(profile):
        slave.setReal([y], [value])
        assert slave.getReal([y]) == [max(value, 0.0)]
        slave.doStep(k * 1e-3, 1e-3)
    warnings = [r for r in log.records if r[1] == "logStatusWarning"]
    assert len(warnings) == 2, log.text()
    assert all(r[0] == 1 for r in warnings), warnings  # fmi2Warning
    assert "DG1.load.Y = -0.003 S is negative: set to 0" in warnings[0][2]
    assert "DG1.load.Y = -0.004 S" in warnings[1][2]
    assert np.isfinite(slave.getReal(real_vrs(unpacked))).all()
    slave.freeInstance()


def test_logging_on_gives_a_few_lines_not_one_per_step(unpacked):
    """loggingOn = true for 2 s at h = 1e-4 (20 000 steps, inputs set every step, a load.Y
    dipping below 0 twice): the status lines of the events only. logCalls and logStep
    come when named in fmi2SetDebugLogging, and stop when unnamed."""
    md, unzip = unpacked
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="dcmg", instanceName="quiet")
    log = Logged()
    slave.instantiate(callbacks=log.callbacks, loggingOn=True)
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    h, steps = 1e-4, 20_000
    i, y = vr(unpacked, "DG1.load.I"), vr(unpacked, "DG2.load.Y")
    y0 = slave.getReal([y])[0]
    for k in range(steps):
        t = k * h
        dip = 0.3 < t < 0.5 or 1.2 < t < 1.3
        slave.setReal([i, y], [3.0 + np.sin(2 * np.pi * t), -0.01 if dip else y0])
        slave.doStep(t, h)
    lines = len(log.records)
    status = [r for r in log.records if r[1] != "logEnvelope"]
    assert len(status) == 2, log.text()  # the two excursions of load.Y below 0
    # a design with a robust block adds at most one line per envelope crossing
    assert lines - len(status) <= 4, log.text()
    slave.setDebugLogging(True, ["logStep"])
    for k in range(10):
        slave.doStep(2.0 + k * h, h)
    assert len(log.records) == lines + 10
    assert {r[1] for r in log.records[lines:]} == {"logStep"}
    slave.setDebugLogging(False, ["logStep"])
    slave.doStep(2.0 + 10 * h, h)
    assert len(log.records) == lines + 10
    slave.freeInstance()
