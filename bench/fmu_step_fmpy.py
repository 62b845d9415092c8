"""Cost per fmi2DoStep under fmpy's FMU2Slave, model FMU against the trivial FMU.

Usage: python bench/fmu_step_fmpy.py NAME=model.fmu:trivial.fmu [NAME=...] [--steps N]

For each pair, both FMUs are instantiated by fmpy (FMU2Slave: ctypes calls into the
shared library), initialised at t = 0 and stepped with h = 1 ms. Two loops are timed:
``doStep`` alone, and ``doStep`` + ``getReal`` of every output (what a co-simulation
master does each step). The trivial FMU is the same FMI shell built with the cargo feature
``trivial`` (fmi2DoStep returns fmi2OK without running the model), so
model/trivial isolates the cost of the model behind the shell and the Python call. The
figures are the median of 5 repetitions of N steps each.
"""
import argparse
import statistics
import sys
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def per_step_us(path, steps, with_outputs):
    md = read_model_description(path)
    unzip = extract(path)
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    h = 1e-3
    t = 0.0
    # warm-up: the first exact step builds the matrix exponential
    for _ in range(10):
        slave.doStep(t, h)
        t += h
    reps = []
    for _ in range(5):
        t0 = time.perf_counter()
        if with_outputs:
            for _ in range(steps):
                slave.doStep(t, h)
                slave.getReal(outs)
                t += h
        else:
            for _ in range(steps):
                slave.doStep(t, h)
                t += h
        reps.append((time.perf_counter() - t0) / steps * 1e6)
    slave.terminate()
    slave.freeInstance()
    return statistics.median(reps), len(outs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("pairs", nargs="+", help="NAME=model.fmu:trivial.fmu")
    ap.add_argument("--steps", type=int, default=20000)
    a = ap.parse_args()
    print(f"fmpy FMU2Slave, h = 1 ms, median of 5 x {a.steps} steps")
    print(f"{'FMU':<12} {'loop':<22} {'model µs/step':>14} {'trivial µs/step':>16} {'ratio':>7}")
    for pair in a.pairs:
        name, paths = pair.split("=", 1)
        model, trivial = paths.split(":")
        for with_outputs in (False, True):
            m, nout = per_step_us(model, a.steps, with_outputs)
            t, _ = per_step_us(trivial, a.steps, with_outputs)
            loop = f"doStep + getReal({nout})" if with_outputs else "doStep"
            print(f"{name:<12} {loop:<22} {m:>14.2f} {t:>16.2f} {m / t:>7.2f}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
