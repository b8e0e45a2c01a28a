"""Analytic F, G, H and injection Jacobians of every model agree with jax.jacfwd (float64)."""

import json

import numpy as np
import pytest

from jaxnav.jacobians import check_model, worst
from jaxnav.models import MODELS


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_block_agrees_with_autodiff(name):
    rep = check_model(MODELS[name], n_states=40, seed=1)
    for kind in ("F", "G", "H", "T"):
        assert rep[kind], f"{name}: no {kind} block compared"
        for blk, (d, r) in rep[kind].items():
            assert r <= 1e-9, f"{name} {kind} {blk}: rel {r:.2e} abs {d:.2e}"
    # the blocks that must be there: eq 81's F_45, F_57, F_68, F_77, F_88 in the paper's form; with
    # the reset folded into f, the error rows are zero and δa, δw act on v, q directly
    if name == "two_level_verbatim":
        assert {"dp/dv", "dv/da", "dq/dw", "da/da", "dw/dw", "v/da", "q/dw"} <= set(rep["F"])
    elif name.startswith("two_level"):
        assert {"p/v", "v/da", "q/dw", "da/da", "dw/dw"} <= set(rep["F"])
        assert not any(k.startswith(("dp/", "dv/", "dq/")) for k in rep["F"])


def test_checker_detects_a_wrong_jacobian():
    """The checker is not vacuous: a Jacobian with one entry off is reported."""
    m = MODELS["basic"]

    def bad_jacobians(x, u, dt, params):
        F, G = m.jacobians(x, u, dt, params)
        return F.at[0, 3].multiply(1.001), G

    rep = check_model(m._replace(jacobians=bad_jacobians), n_states=5)
    assert rep["F"]["p/v"][1] > 1e-4
    assert worst(rep)[1] > 1e-4


@pytest.mark.slow
def test_cli_check_jacobians_json(capsys):
    from jaxnav.cli import main

    assert main(["check-jacobians", "--json", "--states", "10"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True
    assert set(out["models"]) == set(MODELS)
    for rep in out["models"].values():
        assert rep["worst_rel"] <= 1e-9
        assert np.isfinite(rep["worst_abs"])
