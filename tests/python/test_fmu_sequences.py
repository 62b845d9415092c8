"""Issue 7, item 1 from fmpy: every co-simulation function in every state of the FMI 2.0
state machine. Allowed calls succeed; others return fmi2Error (fmpy raises) with a log
line naming the function. The expected table is written from the standard (FMI 2.0.4
§4.2.4), not taken from the FMU."""

import pytest
from fmpy import read_model_description, extract
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Discard, fmi2Error

from test_fmu_slave import Logged

ALL = ["instantiated", "initializationMode", "stepComplete", "stepFailed", "terminated", "error"]
READ = ["initializationMode", "stepComplete", "stepFailed", "terminated", "error"]
SET = ["instantiated", "initializationMode", "stepComplete"]
ALLOWED = {
    "fmi2SetDebugLogging": ALL,
    "fmi2SetupExperiment": ["instantiated"],
    "fmi2EnterInitializationMode": ["instantiated"],
    "fmi2ExitInitializationMode": ["initializationMode"],
    "fmi2Terminate": ["stepComplete", "stepFailed"],
    "fmi2Reset": ALL,
    "fmi2GetReal": READ,
    "fmi2GetInteger": READ,
    "fmi2GetBoolean": READ,
    "fmi2SetReal": SET,
    "fmi2SetInteger": SET,
    "fmi2SetBoolean": SET,
    "fmi2GetFMUstate": ALL,
    "fmi2SerializeFMUstate": ALL,
    "fmi2DoStep": ["stepComplete"],
    "fmi2GetRealStatus": ["stepComplete", "stepFailed", "terminated"],
    "fmi2GetBooleanStatus": ["stepComplete", "stepFailed", "terminated"],
    "fmi2CancelStep": [],
    "fmi2GetStatus": [],
    "fmi2GetRealOutputDerivatives": [],
}


@pytest.fixture(scope="module")
def unpacked(fmu4):
    return read_model_description(str(fmu4.fmu)), extract(str(fmu4.fmu))


def drive(unpacked, phase):
    md, unzip = unpacked
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="dcmg", instanceName="seq")
    log = Logged()
    s.instantiate(callbacks=log.callbacks)
    if phase == "initializationMode":
        s.enterInitializationMode()
    elif phase in ("stepComplete", "terminated"):
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        if phase == "terminated":
            s.terminate()
    elif phase == "error":
        with pytest.raises(FMICallException):
            s.doStep(0.0, 1e-3)
    elif phase == "stepFailed":
        names = [f"{g}.{k}" for g in ("DG1", "DG2", "DG3", "DG4") for k in ("kP", "kI")]
        s.setReal([vr[n] for n in names], [1e6] * len(names))
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        with pytest.raises(FMICallException) as e:
            s.doStep(0.0, 1e6)
        assert e.value.status == fmi2Discard
    return s, log, vr


CALLS = {
    "fmi2SetDebugLogging": lambda s, vr: s.setDebugLogging(True, []),
    "fmi2SetupExperiment": lambda s, vr: s.setupExperiment(startTime=0.0),
    "fmi2EnterInitializationMode": lambda s, vr: s.enterInitializationMode(),
    "fmi2ExitInitializationMode": lambda s, vr: s.exitInitializationMode(),
    "fmi2Terminate": lambda s, vr: s.terminate(),
    "fmi2Reset": lambda s, vr: s.reset(),
    "fmi2GetReal": lambda s, vr: s.getReal([vr["DG1.V"]]),
    "fmi2GetInteger": lambda s, vr: s.getInteger([vr["control.mode"]]),
    "fmi2GetBoolean": lambda s, vr: s.getBoolean([vr["layers.local"]]),
    "fmi2SetReal": lambda s, vr: s.setReal([vr["DG1.load.I"]], [2.0]),
    "fmi2SetInteger": lambda s, vr: s.setInteger([vr["control.mode"]], [1]),
    "fmi2SetBoolean": lambda s, vr: s.setBoolean([vr["layers.local"]], [True]),
    "fmi2GetFMUstate": lambda s, vr: s.getFMUstate(),
    "fmi2SerializeFMUstate": lambda s, vr: s.serializeFMUstate(s.getFMUstate()),
    "fmi2DoStep": lambda s, vr: s.doStep(0.0, 1e-3),
    "fmi2GetRealStatus": lambda s, vr: s.getRealStatus(2),
    "fmi2GetBooleanStatus": lambda s, vr: s.getBooleanStatus(3),
    "fmi2CancelStep": lambda s, vr: s.cancelStep(),
    "fmi2GetStatus": lambda s, vr: s.getStatus(0),
    "fmi2GetRealOutputDerivatives": lambda s, vr: s.getRealOutputDerivatives([vr["DG1.V"]], [1]),
}


@pytest.mark.parametrize("phase", ALL)
@pytest.mark.parametrize("function", sorted(CALLS))
def test_call_in_state(unpacked, phase, function):
    s, log, vr = drive(unpacked, phase)
    allowed = phase in ALLOWED[function]
    if allowed:
        CALLS[function](s, vr)
    else:
        with pytest.raises(FMICallException) as e:
            CALLS[function](s, vr)
        assert e.value.status == fmi2Error, (function, phase)
        assert function in log.text(), log.text()
    s.freeInstance()
