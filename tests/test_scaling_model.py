"""scripts/scaling_model.py: the model recovers the constants of synthetic records made from it
(per-particle stage costs, messages a + b log2 P, ghosts kappa sqrt(N / P), bytes per ghost,
management's candidates and choice), and predicts from them."""
import math
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))
import scaling_model  # noqa: E402

MACHINE = dict(alpha=1e-6, beta=1e9, alpha_r=3e-6)


def _rank(n, ghosts, fluid, wall_s, peer_candidates=0.0):
    return dict(owned=n, fluid=fluid, ghosts=ghosts, step_wall_s=sum(wall_s.values()),
                wall_s=wall_s, mpi4py={}, petsc={}, peak_rss_bytes=0,
                peer_candidates=peer_candidates)


def _records():
    """One-rank runs costing 2 us (pressure) + 1 us (rest) a particle, 10 iterations a step;
    monitored runs at N = 1e5 on 2, 4, 8 ranks with 100 + 50 log2 P messages, ghosts
    4 sqrt(N / P), 200 bytes a ghost, 30 collectives; management 1e-3 candidates a particle,
    0.02 sqrt(N / P) a step from the peers."""
    records = []
    for n in (1e4, 1e5, 1e6):
        records.append(dict(ranks=1, particles=int(n), pressure_iterations=[10] * 5,
                            setup_wall_s=1.0,
                            per_rank=[_rank(int(n), 0, int(n), {"pressure": 2e-6 * n,
                                                                   "rest": 1e-6 * n})],
                            management_candidates_per_step=1e-3 * n))
    for p in (2, 4, 8):
        n = 100000
        ghosts = 4 * math.sqrt(n / p)
        per_rank = [_rank(n // p, int(round(ghosts)), n // p + (50 if r == 0 else 0), {},
                          0.02 * math.sqrt(n / p)) for r in range(p)]
        monitored = [[100 + 50 * math.log2(p), 200 * q["ghosts"], 30] for q in per_rank]
        records.append(dict(ranks=p, particles=n, pressure_iterations=[10] * 5,
                            per_rank=per_rank, monitored=monitored))
    records.append({"choose": [[1000, 0.005], [10000, 0.05]]})
    return records


def test_the_fit_recovers_the_constants_it_was_made_from():
    model = scaling_model.Model(_records())
    assert model.messages[0] == pytest.approx(100) and model.messages[1] == pytest.approx(50)
    assert model.kappa == pytest.approx(4, rel=1e-3)
    assert model.bytes_per_ghost == pytest.approx(200)
    assert model.collectives == 30
    assert model.imbalance == pytest.approx((12500 + 50) / (12500 + 50 / 8))
    assert model.candidates == pytest.approx(1e-3)
    assert model.peer_candidates == pytest.approx(0.02)
    assert model.choice_seconds == pytest.approx(5e-6)
    assert sum(model.stage_seconds(3e5).values()) == pytest.approx(3e-6 * 3e5)
    assert sum(model.stage_seconds(1e8).values()) == pytest.approx(3e-6 * 1e8)  # held


def test_the_terms_of_a_step():
    model = scaling_model.Model(_records())
    t = model.terms(1.6e7, 16, MACHINE)
    assert t["compute"] == pytest.approx(model.imbalance * 3e-6 * 1e6)
    assert t["messages"] == pytest.approx((100 + 50 * 4) * 1e-6)
    assert t["bytes"] == pytest.approx(200 * 4 * 1000 / 1e9, rel=1e-3)  # ghosts are whole
    assert t["collectives"] == pytest.approx(30 * 3e-6 * 4)
    assert t["peers"] == pytest.approx(5e-6 * 0.02 * 1e3)  # the peers' candidates near the box
    one = model.terms(1.6e7, 1, MACHINE)
    assert one["compute"] == pytest.approx(3e-6 * 1.6e7) and one["messages"] == 0.0


def test_the_report_has_every_section():
    text = scaling_model.report(_records())
    for heading in ("## Measured", "## Compute per stage", "## Communication", "## Check",
                    "## Predictions"):
        assert heading in text
    assert text.count("| 1e+08 |") == 2
