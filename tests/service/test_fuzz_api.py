"""A bounded hypothesis fuzz of the JSON bodies of /runs/validate and /runs over real HTTP: whatever the body,
the answer is never a 500 (docs/rest.md "Limits and errors"). 150 examples per route, at most about 60 s each."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.support.live import Live, served

BUDGET_S = 60.0
KEYS = ["method_name", "description", "scenario", "sequences", "preset", "config", "overrides", "seed", "x"]
CONFIG_KEYS = ["tracking", "mapping", "field", "renderer", "poses", "seed", "bound", "mesh_voxel_m", "iters", "type"]

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=40),
    st.sampled_from(["tiny", "quick", "paper", "plane-a", "hash", "file", "/etc/passwd", "tracking.iters=3"]),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(st.sampled_from(CONFIG_KEYS), st.text(max_size=10)), inner, max_size=4),
    ),
    max_leaves=20,
)
bodies = st.one_of(
    st.dictionaries(st.sampled_from(KEYS), values, max_size=7),
    st.fixed_dictionaries(
        {"method_name": st.text(max_size=30), "scenario": st.just("tiny")},
        optional={
            "preset": st.sampled_from(["quick", "paper", "nope"]),
            "config": st.dictionaries(st.sampled_from(CONFIG_KEYS), values, max_size=4),
            "overrides": st.lists(
                st.builds(
                    lambda k, v: f"{k}={v}",
                    st.sampled_from(CONFIG_KEYS + ["tracking.iters", "poses.path"]),
                    st.text(max_size=20),
                ),
                max_size=4,
            ),
            "sequences": st.lists(st.sampled_from(["plane-a", "plane-b", "x", ""]), max_size=3),
        },
    ),
    values,  # not even an object
)


@pytest.fixture(scope="module")
def live(tmp_path_factory, tiny_root: Path) -> Iterator[Live]:
    from server.db import upgrade_database
    from tests.support.service import make_settings

    settings = make_settings(tmp_path_factory.mktemp("fuzz") / "data")
    upgrade_database(settings.resolved_database_url)
    yield from served(settings, tiny_root)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    from tests.support.service import write_tiny_dataset

    return write_tiny_dataset(tmp_path_factory.mktemp("tiny"))


@pytest.mark.parametrize("route", ["/api/v1/runs/validate", "/api/v1/runs"])
def test_no_json_body_gets_a_500(live: Live, route: str):
    started = time.monotonic()
    seen: dict[int, int] = {}

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(body=bodies)
    def one(body) -> None:
        if time.monotonic() - started > BUDGET_S:
            return  # the time bound: the remaining examples pass without a request
        resp = live.http.post(
            route, content=json.dumps(body), headers={**live.auth, "Content-Type": "application/json"}
        )
        seen[resp.status_code] = seen.get(resp.status_code, 0) + 1
        assert resp.status_code < 500, (body, resp.text[:300])
        assert "Traceback" not in resp.text

    one()
    assert sum(seen.values()) >= 20 and 422 in seen, seen  # it did send requests, and refused some
