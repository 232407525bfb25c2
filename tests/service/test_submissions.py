"""The text fields and numbers of an engine submission: within their limits, finite, each refusal naming the field."""

from __future__ import annotations


import pytest

from tests.support.live import RUN, Live, refused

pytestmark = pytest.mark.usefixtures("no_traceback")


@pytest.mark.services
@pytest.mark.parametrize(
    ("field", "value", "says"),
    [
        ("method_name", "m" * 201, "at most 200 characters"),
        ("method_name", "a\x00b", "control or bidirectional"),
        ("method_name", "\u202eabc", "control or bidirectional"),
        ("method_name", " \t ", "must not be blank"),
        ("description", "d" * 5001, "at most 5000 characters"),
        ("seed", None, "config.seed"),
    ],
)
def test_engine_submission_text_fields_have_limits(live_pg: Live, field: str, value, says: str):
    body = {**RUN, field: value} if field != "seed" else {**RUN, "overrides": [f"seed={2**32}"]}
    resp = refused(live_pg, "POST", "/api/v1/runs", 422, says, json=body, headers=live_pg.auth)
    assert resp.json()["detail"][0]["field"] in (field, "config.seed")


def test_infinite_numbers_in_a_config_get_422(live: Live):
    body = (
        '{"method_name": "m", "scenario": "tiny", "preset": "quick", "config": null, "overrides": ["mapping.lr=inf"]}'
    )
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        422,
        "config.mapping.lr",
        content=body,
        headers={"Content-Type": "application/json"},
    )


@pytest.mark.parametrize(
    ("body", "field", "says"),
    [
        ({"sequences": ["plane-a", "plane-a"]}, "sequences", "plane-a listed twice"),
        ({"preset": ""}, "preset", "an empty preset names none"),
        ({"preset": "   "}, "preset", "an empty preset names none"),
    ],
)
def test_a_sequence_listed_twice_or_an_empty_preset_is_a_422_naming_the_field(
    live: Live, body: dict, field: str, says: str
):
    for path, headers in (("/api/v1/runs/validate", {}), ("/api/v1/runs", live.auth)):
        resp = refused(live, "POST", path, 422, says, json={**RUN, **body}, headers=headers)
        assert [d["field"] for d in resp.json()["detail"]] == [field]
