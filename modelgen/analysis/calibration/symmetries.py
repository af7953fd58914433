"""What the data cannot separate: the near-null directions and the parallel pairs of the
constants' sensitivities (SVD over every constant: fitted, held and the nominals), in plain
words."""

from __future__ import annotations

import numpy as np

from ...spec import ModelSpec
from .model import _Model


def _svd_report(md: _Model, Jall: np.ndarray, names: list[str]) -> dict:
    """What the data cannot separate, over every constant (fitted, held, nominals).

    Columns are sensitivities to relative changes (``q = value / scale``), so a null direction
    is the vector of exponents of an unseen product: ``(beta_nom +1, Vo +1)`` means only
    ``beta_nom / Vo`` is seen.  Reported: directions of the SVD with relative singular value
    below 1e-3, and pairs of constants whose sensitivity columns are parallel to 0.995 or
    better (a pair the recording sees only as a ratio or product, e.g. beta_nom and Vo: the
    two-chamber stiffening separates them only weakly).
    """
    norms = np.linalg.norm(Jall, axis=0)
    keep = norms > 1e-12 * max(norms.max(), 1e-300)
    kept = [n for n, k in zip(names, keep) if k]
    J = Jall[:, keep]
    _, sv, Vt = np.linalg.svd(J, full_matrices=False)
    dirs = []
    for sval, v in zip(sv, Vt):
        if sval / sv[0] < 1e-3:
            v = v / np.max(np.abs(v))
            big = {kept[i]: float(v[i]) for i in np.argsort(-np.abs(v)) if abs(v[i]) > 0.05}
            dirs.append({"sigma_rel": float(sval / sv[0]), "direction": big})
    Jn = J / norms[keep]
    cos = Jn.T @ Jn
    pairs = []
    for i in range(len(kept)):
        for j in range(i + 1, len(kept)):
            if abs(cos[i, j]) >= 0.995:
                ratio = -float(J[:, i] @ J[:, j]) / float(J[:, j] @ J[:, j])
                pairs.append({"constants": [kept[i], kept[j]], "cosine": float(cos[i, j]),
                              "direction": {kept[i]: 1.0, kept[j]: ratio}})
    partners = {}
    for nom in [q.nominal for q in md.spec.parameters]:
        if nom not in kept:
            continue
        i = kept.index(nom)
        c = np.abs(cos[i]).copy()
        c[i] = 0
        j = int(np.argmax(c))
        ratio = -float(J[:, i] @ J[:, j]) / float(J[:, j] @ J[:, j])
        partners[nom] = {"constants": [nom, kept[j]], "cosine": float(cos[i, j]),
                         "direction": {nom: 1.0, kept[j]: ratio}}
    return {"constants": kept, "unseen": [n for n, k in zip(names, keep) if not k],
            "singular_values_rel": [float(x / sv[0]) for x in sv], "near_null": dirs,
            "parallel_pairs": pairs, "nominal_partners": partners}


def _symmetry_text(spec: ModelSpec, direction: dict, fitted: dict) -> str:
    """Plain words for an unseen direction (exponents of relative changes)."""
    names = sorted(direction, key=lambda n: -abs(direction[n]))
    if len(names) == 2:
        a, b = names
        r = direction[a] / direction[b]       # invariant: a / b^r
        seen = f"{a} / {b}" if abs(r - 1) < 0.05 else f"{a} / {b}^{r:.3g}"
        seen = f"only {seen} is seen"
    elif len(names) == 1:
        seen = f"{names[0]} is not seen"
    else:
        seen = ("moving them together along these relative changes leaves the outputs "
                "unchanged; only combinations invariant under it are seen")
    nominals = {q.nominal: q.name for q in spec.parameters}
    held = [n for n in names if n not in fitted]
    moved = [n for n in names if n in fitted]
    txt = seen
    if held and moved:
        txt += (f"; with {', '.join(held)} held, {', '.join(moved)} absorbs any deviation of "
                f"{', '.join(held)} from its value")
        aug = [nominals[n] for n in held if n in nominals]
        if aug:
            txt += (f": on a plant whose {', '.join(aug)} differs from the datasheet, the "
                    f"calibrated {', '.join(moved)} is an effective value and the bank's "
                    f"{', '.join(aug)} estimate stays at nominal")
    elif held:
        txt += "; all of them are held, so nothing is lost"
    return txt


def _svd_over_constants(md: _Model, sens) -> dict:
    """:func:`_svd_report` of the sensitivities to every constant the model has, the
    recordings stacked."""
    n_s = len(md.names)
    Jall = np.vstack([Jw[:, :, n_s:].reshape(-1, Jw.shape[2] - n_s) for _, Jw in sens])
    return _svd_report(md, Jall, md.const_names)


def _symmetries(spec: ModelSpec, svd: dict, fitted: dict) -> list[dict]:
    """The report's symmetries: the parallel pairs (and each nominal's partner parallel to 0.95
    or better) and the near-null directions of ``svd``, each with its meaning in words."""
    symmetries = []
    pairs = list(svd["parallel_pairs"])
    for pr in svd["nominal_partners"].values():
        if abs(pr["cosine"]) >= 0.95 and \
                set(pr["constants"]) not in [set(q["constants"]) for q in pairs]:
            pairs.append(pr)
    for pr in pairs:
        a, b = pr["constants"]
        direction = {k: round(v, 2) for k, v in pr["direction"].items()}
        symmetries.append({"constants": [a, b], "cosine": pr["cosine"], "direction": direction,
                           "meaning": _symmetry_text(spec, direction, fitted)})
    for dct in svd["near_null"]:
        direction = {k: round(v, 2) for k, v in dct["direction"].items() if abs(v) >= 0.05}
        symmetries.append({"constants": sorted(direction), "sigma_rel": dct["sigma_rel"],
                           "direction": direction,
                           "meaning": _symmetry_text(spec, direction, fitted)})
    return symmetries
