"""The window fit's outcomes decided inside its steps, and its result's construction."""

import dataclasses

import pytest
from closedloop_data import closed_loop

from vctlog.identify import ActuatorIdentifier, FitResult, FitStatus, IdentifySettings


def test_a_null_band_of_zero_width_is_unidentifiable_with_the_windows_counts():
    """The excitation checks pass, then the range step finds no room for the null: the
    window is reported, not raised, with the same counts as one the checks reject."""
    data = closed_loop(100.0, 0)
    settings = dataclasses.replace(IdentifySettings(), null_halfwidth=0.0)
    r = ActuatorIdentifier(settings).fit(data.frame)
    assert r.status is FitStatus.UNIDENTIFIABLE
    assert r.note == "duty range too narrow around its rest value"
    assert r.model is None and r.parameters is None
    assert r.excitation is not None and r.excitation.identifiable
    ok = ActuatorIdentifier().fit(data.frame)
    assert ok.status is FitStatus.OK, ok.note
    assert (r.n_train, r.n_valid) == (ok.n_train, ok.n_valid)
    assert r.duty_range == r.excitation.duty_range


def test_fit_result_takes_keywords_only():
    with pytest.raises(TypeError):
        FitResult(FitStatus.FAILED, "direct", "a note")
    r = FitResult(status=FitStatus.FAILED, method="direct", note="a note")
    assert r.status == "failed" and r.model is None
