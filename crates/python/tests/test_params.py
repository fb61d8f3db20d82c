"""Keyword parameters: the core's defaults, read from it, and errors naming the parameter."""

import pytest

import dualbracket


def test_defaults_are_the_cores():
    dual, thesis = dualbracket.default_params("dual"), dualbracket.default_params("thesis")
    # The thesis method (docs/design.md#thesis): T = 1 focus step, beta = 1, windows 3x3, W_a = 1/a for the thesis;
    # the dual method's threshold is 2.75 steps (pipeline/params.rs DUAL_THRESHOLD).
    assert thesis["credibility_threshold"] == 1.0
    assert dual["credibility_threshold"] == 2.75
    assert thesis["beta"] == 1.0 and thesis["window"] == 3 and thesis["mean_window"] == 3
    assert thesis["weights"] == "thesis" and dual["operator"] == "teng"
    assert dual["lambda_"] is None and dual["radius"] is None
    assert {k for k in dual if dual[k] != thesis[k]} == {"credibility_threshold"}
    assert len(dual) >= 30


def test_a_parameter_changes_the_run(sim):
    base = dualbracket.depth_from_arrays(**sim.depth_kwargs())
    strict = dualbracket.depth_from_arrays(**sim.depth_kwargs(), credibility_threshold=0.5)
    assert strict.params["credibility_threshold"] == 0.5
    assert strict.unreliable.sum() > base.unreliable.sum()
    uniform = dualbracket.depth_from_arrays(**sim.depth_kwargs(), method="thesis", weights=[1, 1, 1])
    assert uniform.summary["aperture_weights"] == [1.0, 1.0, 1.0]


@pytest.mark.parametrize(
    "params, error, says",
    [
        (dict(beta=-1), ValueError, "beta: must be positive"),
        (dict(window=4), ValueError, "window: must be odd"),
        (dict(operator="sobel"), ValueError, "operator: unknown operator"),
        (dict(measure_stride=0), ValueError, "measure_stride: must be at least 1"),
        (dict(tv_tau=float("nan")), ValueError, "tv_tau: must be finite"),
        (dict(weights=[1, 0, 1]), ValueError, "weights: every weight must be positive"),
        (dict(beta="big"), TypeError, "beta: expected a number, got str"),
        (dict(align=1), TypeError, "align: expected True or False"),
        (dict(radius=2.5), TypeError, "radius: expected an integer"),
        (dict(betta=1.0), TypeError, 'unknown parameter "betta"'),
    ],
)
def test_bad_values_name_the_parameter(sim, params, error, says):
    with pytest.raises(error, match=says):
        dualbracket.check_params(**params)
    with pytest.raises(error, match=says):
        dualbracket.depth_from_arrays(**sim.depth_kwargs(), **params)


def test_weights_must_match_the_apertures(sim):
    with pytest.raises(ValueError, match="weights: 2 weights given for a stack of 3 apertures"):
        dualbracket.depth_from_arrays(**sim.depth_kwargs(), weights=[1.0, 0.5])


def test_unknown_method():
    with pytest.raises(ValueError, match='method: unknown method "fast"'):
        dualbracket.check_params("fast")
