"""The secondary sharing layer's gains from a design file, for the independent references
(DESIGN-FORMAT.md, FMU-INTERFACE.md; no dcmg code): per undirected link {a, b} of
`secondary.links` the integral and proportional gains k_ab = k_ba, kp_ab = kp_ba, the
link's own `[a, b, k, k_p]` (either may be null) or else the block's `k`, `k_p`. Without a
`secondary` block the FMU's defaults: k = 1, k_p = 0.5 on the consensus links in either
direction (links and non-zero k_ij), or on every pair of DGs joined by a line when there
are none.
"""

import numpy as np


def sharing_gains(design, block=None):
    """(K2, KP2): symmetric N x N matrices of k_ij and kp_ij, zero diagonal; `block`
    replaces the design's `secondary` block."""
    m = design["microgrid"]
    ids = [g["id"] for g in m["dgs"]]
    n = len(ids)
    K2, KP2 = np.zeros((n, n)), np.zeros((n, n))
    sec = block if block is not None else design.get("secondary")
    if sec:
        for link in sec["links"]:
            i, j = ids.index(link[0]), ids.index(link[1])
            own = link[2:] if len(link) == 4 else [None, None]
            K2[i, j] = K2[j, i] = sec["k"] if own[0] is None else own[0]
            KP2[i, j] = KP2[j, i] = sec["k_p"] if own[1] is None else own[1]
        return K2, KP2
    K = np.array(design["distributed"]["k"])
    pairs = [(ids.index(f), ids.index(t)) for f, t in design["distributed"].get("links", [])]
    pairs += [(i, j) for i in range(n) for j in range(n) if i != j and K[i, j] != 0]
    if not pairs:
        pairs = [(ids.index(l["from"]), ids.index(l["to"])) for l in m["lines"]]
    for i, j in pairs:
        if i != j:
            K2[i, j] = K2[j, i] = 1.0
            KP2[i, j] = KP2[j, i] = 0.5
    return K2, KP2
