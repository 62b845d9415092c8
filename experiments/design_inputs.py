"""Input and start values read off a design file, for the experiments (run.py, limits.py)."""


def ids_of(design):
    return [d["id"] for d in design["microgrid"]["dgs"]]


def base_loads(design):
    """Design loads as input values: {name: value}."""
    out = {}
    for d in design["microgrid"]["dgs"]:
        r = d["load"]["r"]
        out[f"{d['id']}.load.Y"] = 0.0 if r is None else 1.0 / r
        out[f"{d['id']}.load.I"] = d["load"]["i"]
    return out


def equilibrium_start(design):
    """Start values that put the FMU at the design's equilibrium (V0, I_t0, I0; not the
    FMU's own steady start, so that every mode starts from the same state)."""
    eq = design["equilibrium"]
    start = {"init.steady_state": False}
    for k, d in enumerate(design["microgrid"]["dgs"]):
        start[f"{d['id']}.V0"] = eq["v_ref"][k]
        start[f"{d['id']}.I_t0"] = eq["i_t"][k]
    for k, line in enumerate(design["microgrid"]["lines"]):
        start[f"{line['id']}.I0"] = eq["i_line"][k]
    return start
