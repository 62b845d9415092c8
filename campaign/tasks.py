"""What a Dask worker runs: one design task per (microgrid, design recipe), one row task
per (microgrid, mode). Arguments and results are plain data and bytes, never paths.

design_task (N, seed, recipe):
    `dcmg generate --dgs N --seed S` → `dcmg synthesize … --allow-uncertified` (a failing
    certificate is recorded, not fatal) → the independent re-check (campaign.recheck) →
    `dcmg secondary` (when the recipe asks) → `dcmg package`. Returns a DesignResult with
    the design JSON and the FMU archive as bytes; a failing stage is caught and named.
    A failing `dcmg secondary` (non-zero exit, e.g. its certificate does not hold) is the
    failed stage `secondary` of every row whose mode uses the layer, its stderr the row's
    error; the primary design is packaged instead, so that the runs without the layer
    (and droop rows) are still simulated. The designed network's columns (`sec_*`,
    `network_fields`) are read from the packaged design.
row_task (DesignResult, mode, scenarios):
    writes the FMU bytes to a private temporary directory, runs every scenario variant
    (campaign.scenarios: one per (secondary, limits) pair of a scenario) and returns one
    row (a dict of the columns of campaign.store). Every error becomes the row's
    `status = "error"`, `stage`, `error`.

Timing columns (`time_*_s`) are wall-clock seconds on the worker.

May use: campaign.dcmgbin, campaign.recheck, campaign.scenarios (row tasks only), the
`dcmg` binary.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import shlex
import socket
import tempfile
import time
import traceback
from typing import Any

from . import dcmgbin
from .recheck import CheckSettings, recheck
from .spec import DesignRecipe, Mode, Scenario


@dataclasses.dataclass
class DesignResult:
    """The outcome of a design task: the design and FMU bytes (None after a failure) and the
    row columns the design decides."""

    ok: bool
    fields: dict[str, Any]
    design_json: bytes | None = None
    fmu: bytes | None = None


def generate_args(n: int, seed: int, radius: float, spread: float) -> list[str]:
    """`dcmg generate` arguments of microgrid (N, seed) (output appended by the caller)."""
    return ["generate", "--dgs", str(n), "--seed", str(seed), "--radius", repr(radius), "--spread", repr(spread)]


def synthesize_args(recipe: DesignRecipe, has_envelope_flag: bool, has_secondary_flag: bool = False) -> list[str]:
    """`dcmg synthesize` arguments after the microgrid file, for a binary with or without
    the `--envelope` option (without the output and `--allow-uncertified`). A binary whose
    `synthesize` designs the sharing layer itself (`--primary-consensus`) is asked for the
    primary design alone (`--secondary none`): the campaign designs the layer in its own,
    timed stage (`dcmg secondary`) when the recipe asks, on the primary design the product
    ships with it (`--primary-consensus off`), else keeps the paper's controller."""
    args = list(recipe.synthesize)
    if has_envelope_flag and recipe.envelope is not None:
        args += ["--envelope", recipe.envelope]
    if has_secondary_flag and "--secondary" not in args:
        args += ["--secondary", "none"]
        if recipe.secondary and "--primary-consensus" not in args:
            args += ["--primary-consensus", "off"]
    return args


def reproduce_command(n: int, seed: int, radius: float, spread: float, synth: list[str]) -> str:
    """One shell line that regenerates the microgrid and re-runs its synthesis; it exits
    non-zero when the certificate does not hold (no `--allow-uncertified`)."""
    gen = " ".join(shlex.quote(a) for a in generate_args(n, seed, radius, spread))
    syn = " ".join(shlex.quote(a) for a in synth)
    return f"dcmg {gen} -o g.json && dcmg synthesize g.json {syn} -o d.json"


def _worker() -> str:
    """The Dask worker's name if it has a string one (`dask worker --name`), else its address;
    host:pid outside Dask."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"
    return worker.name if isinstance(worker.name, str) else str(worker.address)


def _fail(fields: dict[str, Any], stage: str, exc: BaseException) -> DesignResult:
    fields.update(status="error", stage=stage, error=_message(exc))
    return DesignResult(ok=False, fields=fields)


def _message(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if not isinstance(exc, (dcmgbin.DcmgError, ValueError)):
        last = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
        where = f" (at {last[0].filename.rsplit('/', 1)[-1]}:{last[0].lineno})" if last else ""
        text = f"{type(exc).__name__}: {text}{where}"
    return text[:2000]


def design_task(n: int, seed: int, recipe: DesignRecipe, radius: float, spread: float,
                check: dict[str, Any], timeout: float) -> DesignResult:
    """Generate, synthesise, re-check, add the secondary layer and package (module doc)."""
    started = time.perf_counter()
    fields: dict[str, Any] = {"design": recipe.name, "status": "ok", "stage": "", "error": ""}
    try:
        fields["dcmg_version"] = dcmgbin.version()
        has_flag = dcmgbin.supports("synthesize", "--envelope")
        has_secondary = dcmgbin.supports("synthesize", "--primary-consensus")
    except dcmgbin.DcmgError as exc:
        return _fail(fields, "dcmg", exc)
    synth = synthesize_args(recipe, has_flag, has_secondary)
    fields["reproduce"] = reproduce_command(n, seed, radius, spread, synth)
    if recipe.needs_envelope and not has_flag:
        return _fail(fields, "synthesize", RuntimeError(
            f"design {recipe.name!r} needs a load-envelope designer, but {dcmgbin.locate()} "
            "has no `synthesize --envelope` option; no envelope design was attempted"))
    with tempfile.TemporaryDirectory(prefix="dcmg-campaign-") as tmp:
        d = pathlib.Path(tmp)
        try:
            dcmgbin.run([*generate_args(n, seed, radius, spread), "-o", d / "grid.json"], timeout)
            fields["n_lines"] = len(json.loads((d / "grid.json").read_text())["lines"])
        except (dcmgbin.DcmgError, OSError, ValueError, KeyError) as exc:
            return _fail(fields, "generate", exc)
        t0 = time.perf_counter()
        try:
            dcmgbin.run(["synthesize", d / "grid.json", *synth, "--allow-uncertified", "-o", d / "design.json"], timeout)
            design = json.loads((d / "design.json").read_text())
        except (dcmgbin.DcmgError, OSError, ValueError) as exc:
            fields["time_synthesize_s"] = time.perf_counter() - t0
            return _fail(fields, "synthesize", exc)
        fields["time_synthesize_s"] = time.perf_counter() - t0
        cert = design.get("certificate", {})
        fields.update(
            cert_holds=bool(cert.get("holds")), cert_performance_output=str(cert.get("performance_output", "")),
            cert_gamma=_num(cert.get("gamma")), cert_hinf_performance=_num(cert.get("hinf_performance")),
            cert_gamma_all=_num(cert.get("gamma_all")), cert_hinf_norm=_num(cert.get("hinf_norm")),
            cert_max_real_eig=_num(cert.get("max_real_eig")),
            n_links=len(design.get("distributed", {}).get("links", [])))
        t0 = time.perf_counter()
        try:
            rc = recheck(design, CheckSettings(**check), seed)
        except Exception as exc:  # noqa: BLE001 - a failing re-check is a row, not a crash
            fields["time_recheck_s"] = time.perf_counter() - t0
            return _fail(fields, "recheck", exc)
        fields["time_recheck_s"] = time.perf_counter() - t0
        fields.update(
            recheck_abscissa=rc.abscissa, recheck_hinf_performance=rc.hinf_performance, recheck_hinf_all=rc.hinf_all,
            recheck_agrees=rc.agrees, recheck_confirms=rc.confirms, recheck_notes="; ".join(rc.notes),
            robust_present=rc.robust_present, robust_holds=rc.robust_holds, robust_fraction=rc.robust_fraction,
            robust_gamma=rc.robust_gamma, box_points=rc.box_points, box_abscissa_max=rc.box_abscissa_max,
            box_hinf_max=rc.box_hinf_max, box_confirms=rc.box_confirms)
        if recipe.robust and not rc.robust_present:
            return _fail(fields, "recheck", RuntimeError(
                f"design {recipe.name!r} must carry a `robust` block (DESIGN-FORMAT.md); this one has none"))
        to_package = d / "design.json"
        if recipe.secondary:
            t0 = time.perf_counter()
            try:
                dcmgbin.run(["secondary", d / "design.json", "-o", d / "design2.json"], timeout)
                sec = json.loads((d / "design2.json").read_text()).get("secondary", {})
                fields["secondary_holds"] = bool(sec.get("certificate", {}).get("holds"))
                to_package = d / "design2.json"
            except (dcmgbin.DcmgError, OSError, ValueError) as exc:
                # the stage failed: recorded as the error of every row whose mode uses the
                # secondary layer (row_task); the primary design is still packaged, so the
                # runs without the layer (and droop) are simulated
                fields["secondary_error"] = _message(exc)
            fields["time_secondary_s"] = time.perf_counter() - t0
        try:
            fields.update(network_fields(json.loads(to_package.read_text())))
        except (OSError, ValueError, TypeError) as exc:  # a malformed `secondary` block
            return _fail(fields, "secondary", exc)
        t0 = time.perf_counter()
        try:
            dcmgbin.run(["package", to_package, "-o", d / "grid.fmu"], timeout)
            fmu = (d / "grid.fmu").read_bytes()
        except (dcmgbin.DcmgError, OSError) as exc:
            fields["time_package_s"] = time.perf_counter() - t0
            return _fail(fields, "package", exc)
        fields["time_package_s"] = time.perf_counter() - t0
        fields["time_design_task_s"] = time.perf_counter() - started
        return DesignResult(ok=True, fields=fields, design_json=to_package.read_bytes(), fmu=fmu)


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


def network_fields(design: dict[str, Any]) -> dict[str, Any]:
    """The designed sharing network's columns (DESIGN-FORMAT.md `secondary`): link count,
    candidates, cost, whether every single-link loss (`n_minus_1`) is certified, the
    certified delay margin; None where the design has no such field (older designs)."""
    sec = design.get("secondary")
    if not isinstance(sec, dict):
        return {}
    n1 = sec.get("n_minus_1")
    delay = sec.get("delay") or {}
    links = sec.get("links")
    return {
        "sec_links": None if links is None else len(links),
        "sec_candidates": None if sec.get("candidates") is None else int(sec["candidates"]),
        "sec_cost": None if sec.get("cost") is None else float(sec["cost"]),
        "sec_n_minus_1": None if n1 is None else all(isinstance(e, dict) and e.get("holds") is True for e in n1),
        "sec_tau_max_s": None if delay.get("tau_max_s") is None else float(delay["tau_max_s"]),
    }


def row_task(design: DesignResult, n: int, seed: int, mode: Mode, scenarios: list[Scenario],
             step: float) -> dict[str, Any]:
    """One row: the design's columns plus every scenario variant's metrics (module doc)."""
    started = time.perf_counter()
    row: dict[str, Any] = {"seed": seed, "n_dgs": n, "mode": mode.name, "control": mode.control, **design.fields}
    row["worker"] = _worker()
    if not design.ok:
        row["time_task_s"] = time.perf_counter() - started
        return row
    if mode.secondary_applies and design.fields.get("secondary_error"):
        # `dcmg secondary` failed: this mode's stage failed; the runs without the layer go on
        row.update(status="error", stage="secondary", error=design.fields["secondary_error"])
    from . import scenarios as sims  # fmpy and experiments/ are needed only from here on

    spec_design = json.loads(design.design_json)
    has_secondary = "secondary" in spec_design
    t0 = time.perf_counter()
    discards = 0
    with tempfile.TemporaryDirectory(prefix="dcmg-campaign-") as tmp:
        path = pathlib.Path(tmp) / "grid.fmu"
        path.write_bytes(design.fmu)
        fmu = sims.open_fmu(path)
        try:
            for sc in scenarios:
                for v in sc.variants():
                    if v.secondary and not (mode.secondary_applies and has_secondary):
                        continue  # not applicable (droop) or no secondary block: columns stay null
                    try:
                        m = sims.run(fmu, spec_design, sc, seed, mode.control, v, step)
                    except Exception as exc:  # noqa: BLE001 - recorded in the row
                        row.update(status="error", stage=f"scenario {v.prefix}", error=_message(exc))
                        continue
                    discards += m.discards
                    row.update({f"{v.prefix}_worst_dev_v": m.worst_dev_v, f"{v.prefix}_settling_s": m.settling_s,
                                f"{v.prefix}_spread_end": m.spread_end, f"{v.prefix}_discards": m.discards})
                    if v.limits:
                        row.update({f"{v.prefix}_limited_fraction": m.limited_fraction,
                                    f"{v.prefix}_limited_max": m.limited_max})
                    if sc.kind == "release":
                        row.update({f"{v.prefix}_release_dev_v": m.release_dev_v,
                                    f"{v.prefix}_release_band_s": m.release_band_s})
                        if v.limits:
                            row[f"{v.prefix}_release_bound_v"] = m.release_bound_v
        finally:
            fmu.close()
    row["discards"] = discards
    row["time_simulate_s"] = time.perf_counter() - t0
    row["time_task_s"] = time.perf_counter() - started
    return row
