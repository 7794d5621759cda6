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
