from __future__ import annotations

import pytest
from pydantic import ValidationError

from api_schemas.errors import HTTP_STATUS, ErrorCode
from api_schemas.jobs import JOB_OPTIONS, MonocularOptions


def test_options_are_discriminated_by_kind():
    assert isinstance(JOB_OPTIONS.validate_python({"kind": "monocular"}), MonocularOptions)
    assert JOB_OPTIONS.validate_python({"kind": "multiview"}).kind == "multiview"
    with pytest.raises(ValidationError):
        JOB_OPTIONS.validate_python({"kind": "monocular", "unknown": 1})
    with pytest.raises(ValidationError):
        JOB_OPTIONS.validate_python({"kind": "teleport"})


def test_every_error_code_has_an_http_status():
    assert set(HTTP_STATUS) == set(ErrorCode)
    assert HTTP_STATUS[ErrorCode.unsupported_media] == 415
    assert HTTP_STATUS[ErrorCode.payload_too_large] == 413


def test_image_options_name_their_method_and_stages():
    opts = JOB_OPTIONS.validate_python({"kind": "image", "method": "implicit",
                                        "until": "clothed shape"})
    assert (opts.method, opts.resolution, opts.until) == ("implicit", 96, "clothed shape")
    assert HTTP_STATUS[ErrorCode.image_too_small] == 422
    with pytest.raises(ValidationError):
        JOB_OPTIONS.validate_python({"kind": "image", "method": "magic"})
    with pytest.raises(ValidationError, match="switched off"):
        JOB_OPTIONS.validate_python({"kind": "image", "clothed_shape": False,
                                     "until": "clothed shape"})


def test_fit_kinds_take_a_solver():
    # learned where it was measured ahead (one person, one video); classical elsewhere
    defaults = {"monocular": "learned", "multiview": "classical", "multi_person": "classical",
                "image": "classical", "parts": "classical"}
    for kind, default in defaults.items():
        assert JOB_OPTIONS.validate_python({"kind": kind}).solver == default
        other = "classical" if default == "learned" else "learned"
        opts = JOB_OPTIONS.validate_python({"kind": kind, "solver": other})
        assert opts.solver == other
        with pytest.raises(ValidationError):
            JOB_OPTIONS.validate_python({"kind": kind, "solver": "psychic"})
