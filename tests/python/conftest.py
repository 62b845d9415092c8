"""Shared pytest fixtures: the repository, the built `dcmg` tool, the example microgrids,
and FMUs built from freshly synthesised designs (never hand-typed gains).

Run from the repository root with the README's venv:
    /work/main/.venv/bin/python -m pytest tests/python
"""

import ctypes
import dataclasses
import json
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # the `campaign` package (its numeric re-checks are shared)


@pytest.fixture(scope="session")
def repo_root() -> pathlib.Path:
    return ROOT


@pytest.fixture(scope="session")
def dcmg_bin(repo_root) -> pathlib.Path:
    """target/release/dcmg, built with `cargo build --release` if it is missing."""
    exe = repo_root / "target" / "release" / "dcmg"
    if not exe.exists():
        subprocess.run(["cargo", "build", "--release"], cwd=repo_root, check=True)
    return exe


@pytest.fixture(scope="session")
def examples(repo_root) -> dict:
    """The shipped microgrids by name: {'paper-4dg': Path, ...}."""
    return {p.stem: p for p in sorted((repo_root / "examples").glob("*.json"))}


def run_dcmg(dcmg_bin, *args) -> subprocess.CompletedProcess:
    """Run the CLI; raise with its stderr on failure."""
    proc = subprocess.run([str(dcmg_bin), *map(str, args)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"dcmg {' '.join(map(str, args))} failed:\n{proc.stderr}")
    return proc


def initialized_slave(fmu, name, start=None):
    """An fmpy slave of the FMU file `fmu`, past fmi2ExitInitializationMode, with the
    values of `start` ({variable name: value}; bool → setBoolean, int → setInteger, float →
    setReal) set before initialization. Returns (slave, {name: value reference})."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(fmu))
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    for var, value in (start or {}).items():
        if isinstance(value, bool):
            slave.setBoolean([vrs[var]], [value])
        elif isinstance(value, int):
            slave.setInteger([vrs[var]], [value])
        else:
            slave.setReal([vrs[var]], [value])
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, vrs


def synthesize(dcmg_bin, microgrid, out, modes=("certified", "paper", "local")) -> str:
    """Synthesise the paper's controller (no sharing layer: `--secondary none`, so the
    certified design co-designs its consensus links and exercises the most of the primary
    loop) with the first mode the CLI accepts; returns the mode used."""
    errors = []
    for mode in modes:
        proc = subprocess.run(
            [str(dcmg_bin), "synthesize", str(microgrid), "-o", str(out),
             "--mode", mode, "--allow-uncertified", "--secondary", "none"],
            capture_output=True, text=True)
        if proc.returncode == 0:
            return mode
        errors.append(f"--mode {mode}: {proc.stderr.strip()}")
    raise RuntimeError("dcmg synthesize failed:\n" + "\n".join(errors))


@dataclasses.dataclass
class BuiltFmu:
    name: str
    fmu: pathlib.Path
    design_file: pathlib.Path
    mode: str

    @property
    def design(self) -> dict:
        return json.loads(self.design_file.read_text())


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory, dcmg_bin, examples) -> dict:
    """FMUs of the shipped microgrids, each from a fresh design: {'paper-4dg': BuiltFmu}."""
    out = tmp_path_factory.mktemp("fmus")
    built = {}
    for name in ("paper-4dg", "paper-10dg"):
        design = out / f"{name}.design.json"
        mode = synthesize(dcmg_bin, examples[name], design)
        fmu = out / f"{name}.fmu"
        run_dcmg(dcmg_bin, "package", design, "-o", fmu)
        built[name] = BuiltFmu(name, fmu, design, mode)
    return built


@pytest.fixture(scope="session")
def fmu4(built_fmus) -> BuiltFmu:
    return built_fmus["paper-4dg"]


# fmpy formats the FMU's printf-style log messages in a native proxy (fmpy/logging) that
# keeps ONE process-wide target, set by every `addLoggerProxy` call. A test that registers
# its own logger callback leaves that target pointing at its callback once the test is
# over; when the callback object is freed, the next FMU that logs through fmpy's default
# callbacks (any slave instantiated without its own) calls freed memory. So every test
# ends by pointing the proxy back at fmpy's default printer, through a callback object
# that lives as long as the process.
_DEFAULT_LOGGER = None


@pytest.fixture(autouse=True)
def _fmpy_log_proxy_restored():
    yield
    global _DEFAULT_LOGGER
    try:
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, printLogMessage
        from fmpy.logging import addLoggerProxy
    except ImportError:  # pragma: no cover - an fmpy without the proxy
        return
    if _DEFAULT_LOGGER is None:
        _DEFAULT_LOGGER = fmi2CallbackLoggerTYPE(printLogMessage)
    fresh = fmi2CallbackFunctions()
    fresh.logger = _DEFAULT_LOGGER
    addLoggerProxy(ctypes.byref(fresh))
