"""A model file of one's own whose names are not the paper's: the sensors are ``position`` and
``delta_p``, the process faults ``seal`` (flex-seal stiffness) and ``oil`` (bulk modulus), the
flags ``SL`` and ``OL``; it brings its own truth model (``TRUTHS``) whose sensors carry those names.
Nothing in the runtime knows any of them: they reach it through the generated manifests.

    ehafdd generate --model examples/models/renamed_eha.py --out out/generated
    EHAFDD_GENERATED_DIR=out/generated ehafdd study examples/models/renamed-position-failure.toml \
        --out out/renamed/position
    ehafdd observability --model examples/models/renamed_eha.py --md out/renamed/report.md
"""

import dataclasses

from modelgen.models.eha import make_eha
from modelgen.models.eha_truth import eha_truth
from modelgen.spec import AugmentedParameter, Measurement

SENSORS = {"lvdt": "position", "pressure": "delta_p"}
FAULTS = {"flex_seal": ("seal", "SL"), "bulk_modulus": ("oil", "OL")}


def model():
    base = make_eha("renamed_eha")
    meas = tuple(dataclasses.replace(m, sensor=SENSORS[m.sensor]) for m in base.measurements)
    params = tuple(dataclasses.replace(p, fault=FAULTS[p.fault][0], flag=FAULTS[p.fault][1])
                   for p in base.parameters)
    assert all(isinstance(m, Measurement) for m in meas)
    assert all(isinstance(p, AugmentedParameter) for p in params)
    return dataclasses.replace(base, measurements=meas, parameters=params, truth="renamed_truth",
                               tuning=TUNING)


def truth():
    base = eha_truth()
    sensors = tuple(dataclasses.replace(s, target=SENSORS.get(s.target, s.target))
                    for s in base.sensors)
    return dataclasses.replace(base, name="renamed_truth", sensors=sensors)


# The bank's tuning, declared beside the model (the shipped eha's, in the same structure as a
# bank configuration file).
TUNING = {
    "filter": {"q_rate": {"x": 0.001, "v": 0.001, "Pm": 0.01, "Ksd": 0.3, "beta": 0.3},
               "p0_std": {"x": 0.1, "v": 0.1, "Pm": 0.5, "Ksd": 0.3, "beta": 0.3},
               "r_std": {"x": 20e-6, "pm": 0.05e6},
               "E3": {"r_std": {"pm": 0.1e6}}},
    "residuals": {"threshold": {"Ksd": 0.2, "beta": 0.35}, "persistence_s": 0.005,
                  "clear_s": 0.005, "settle_s": 0.02, "warmup_s": 0.03},
}

MODELS = {"renamed_eha": model}
TRUTHS = {"renamed_truth": truth}
