"""Cost per fmi2DoStep under fmpy's FMU2Slave, model FMU against the trivial FMU.

Usage: python bench/fmu_step_fmpy.py NAME=model.fmu:trivial.fmu [NAME=...] [--steps N]

For each pair, both FMUs are instantiated by fmpy (FMU2Slave: ctypes calls into the
shared library), initialised at t = 0 and stepped with h = 1 ms. Two loops are timed:
``doStep`` alone, and ``doStep`` + ``getReal`` of every output (what a co-simulation
master does each step). The trivial FMU is the same FMI shell built with the cargo feature
``trivial`` (fmi2DoStep returns fmi2OK without running the model), so
model/trivial isolates the cost of the model behind the shell and the Python call. The
figures are CPU time of the Python thread (``time.thread_time``: time the process spent
descheduled on a shared machine does not count; wall clock beside it), medians of 5
repetitions of N steps each; the two FMUs are instantiated side by
side and their repetitions alternate (model, trivial, model, ...), and the ratio is the
median of the per-repetition ratios, so that a change in the load of a shared machine
moves both sides of a ratio instead of one.
"""
import argparse
import statistics
import sys
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def open_slave(path):
    md = read_model_description(path)
    unzip = extract(path)
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, outs


def run(slave, outs, t, h, steps, with_outputs):
    """`steps` steps from t; returns (CPU µs per step of this thread, wall µs per step, the
    new t)."""
    c0 = time.thread_time()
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
    wall = (time.perf_counter() - t0) / steps * 1e6
    return (time.thread_time() - c0) / steps * 1e6, wall, t


def per_step_us(model, trivial, steps, with_outputs, reps=5):
    """Model and trivial FMU live side by side and their repetitions alternate, so a change
    of the machine's load hits both: medians of each and the median of the per-repetition
    ratios."""
    h = 1e-3
    pair = [open_slave(model), open_slave(trivial)]
    times = [0.0, 0.0]
    # warm-up: the first exact step builds the matrix exponential
    for k, (slave, outs) in enumerate(pair):
        _, _, times[k] = run(slave, outs, times[k], h, 10, with_outputs)
    cpu, wall = [[], []], [[], []]
    for _ in range(reps):
        for k, (slave, outs) in enumerate(pair):
            c, w, times[k] = run(slave, outs, times[k], h, steps, with_outputs)
            cpu[k].append(c)
            wall[k].append(w)
    for slave, _ in pair:
        slave.terminate()
        slave.freeInstance()
    med = statistics.median
    ratio = med(m / t for m, t in zip(*cpu))
    wall_ratio = med(m / t for m, t in zip(*wall))
    return ([med(cpu[0]), med(cpu[1]), ratio], [med(wall[0]), med(wall[1]), wall_ratio],
            len(pair[0][1]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("pairs", nargs="+", help="NAME=model.fmu:trivial.fmu")
    ap.add_argument("--steps", type=int, default=20000)
    a = ap.parse_args()
    print(f"fmpy FMU2Slave, h = 1 ms, 5 x {a.steps} steps, model and trivial alternating;")
    print("µs per step of the Python thread's CPU time (time.thread_time), wall clock in brackets")
    print(f"{'FMU':<12} {'loop':<22} {'model µs/step':>16} {'trivial µs/step':>16} {'ratio':>13}")
    for pair in a.pairs:
        name, paths = pair.split("=", 1)
        model, trivial = paths.split(":")
        for with_outputs in (False, True):
            cpu, wall, nout = per_step_us(model, trivial, a.steps, with_outputs)
            loop = f"doStep + getReal({nout})" if with_outputs else "doStep"
            cols = [f"{c:.2f} ({w:.2f})" for c, w in zip(cpu, wall)]
            print(f"{name:<12} {loop:<22} {cols[0]:>16} {cols[1]:>16} {cols[2]:>13}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
