"""The token chain (docs/rest.md, "Users and tokens"): a token minted by a token never outlives it, holds no
scope it lacks and is revoked with it; an admin's stand alone. Revoking is never rate-limited; token names hold
no control characters and the CLI escapes what it prints; user names ignore case."""

from __future__ import annotations

from datetime import timedelta

import pytest

from server import models, security
from server.db import session_scope, utcnow
from tests.support.service import Api


def _mint(api: Api, headers: dict[str, str], **body) -> dict:
    resp = api.client.post("/api/v1/tokens", json=body, headers=headers)
    assert resp.status_code == 201, resp.text
    return resp.json()


def _bearer(secret: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {secret}"}


def _me(api: Api, secret: str) -> int:
    return api.client.get("/api/v1/users/me", headers=_bearer(secret)).status_code


def test_a_child_token_never_outlives_its_parent(api: Api):
    parent = _mint(api, api.auth, name="ci", expires_in_days=2)
    expiry = parent["expires_at"]
    inherited = _mint(api, _bearer(parent["token"]), name="child")
    assert inherited["expires_at"] == expiry  # none asked: the parent's
    shorter = _mint(api, _bearer(parent["token"]), name="short", expires_in_days=1)
    assert shorter["expires_at"] < expiry
    resp = api.client.post("/api/v1/tokens", json={"expires_in_days": 3}, headers=_bearer(parent["token"]))
    assert resp.status_code == 422, resp.text
    assert resp.json()["detail"][0]["field"] == "expires_in_days" and "may not outlive it" in resp.text
    with session_scope(api.services.factory) as s:
        rows = {t.name: t for t in s.query(models.ApiToken)}
        assert rows["child"].parent_id == rows["ci"].id and rows["short"].parent_id == rows["ci"].id
        # the parent's expiry passed: its children's has too
        rows["ci"].expires_at = rows["child"].expires_at = utcnow() - timedelta(seconds=1)
    assert _me(api, parent["token"]) == 401 and _me(api, inherited["token"]) == 401


def test_revoking_a_token_revokes_every_token_minted_from_it(api: Api):
    parent = _mint(api, api.auth, name="laptop")
    child = _mint(api, _bearer(parent["token"]), name="script")
    grandchild = _mint(api, _bearer(child["token"]), name="job")
    sibling = _mint(api, api.auth, name="other laptop")
    assert _me(api, grandchild["token"]) == 200
    resp = api.client.delete(f"/api/v1/tokens/{parent['id']}", headers=_bearer(sibling["token"]))
    assert resp.status_code == 200, resp.text
    assert [_me(api, t["token"]) for t in (parent, child, grandchild, sibling)] == [401, 401, 401, 200]
    resp = api.client.get("/api/v1/users/me", headers=_bearer(grandchild["token"]))
    assert "was revoked" in resp.json()["detail"]


def test_a_child_token_has_no_scope_its_parent_lacks(api: Api):
    submit_only = _mint(api, api.admin, name="admin's submit-only", scopes=["submit"])
    resp = api.client.post("/api/v1/tokens", json={"scopes": ["admin"]}, headers=_bearer(submit_only["token"]))
    assert resp.status_code == 403 and "admin" in resp.json()["detail"], resp.text
    with session_scope(api.services.factory) as s:  # the chain's own rule, whatever the route checks first
        admin = security.find_user(s, "admin")
        parent = s.get_one(models.ApiToken, submit_only["id"])
        with pytest.raises(security.TokenRefused, match="lacks admin") as refused:
            security.create_token(s, api.services.secret_key, admin, "x", ["admin"], parent=parent)
        assert refused.value.field == "scopes"


def test_an_admin_mints_long_lived_tokens_that_stand_alone(api: Api):
    admin = _mint(api, api.admin, name="admin for a day", scopes=["submit", "admin"], expires_in_days=1)
    lasting = _mint(api, _bearer(admin["token"]), user="tester", name="tester's server", expires_in_days=365)
    forever = _mint(api, _bearer(admin["token"]), user="tester", name="tester's forever")
    assert lasting["expires_at"] > admin["expires_at"] and forever["expires_at"] is None
    assert api.client.delete(f"/api/v1/tokens/{admin['id']}", headers=api.admin).status_code == 200
    assert _me(api, lasting["token"]) == 200 and _me(api, forever["token"]) == 200


def test_revoking_is_not_counted_against_the_write_rate(api: Api):
    """A leaked token that spent the user's write budget cannot stop the owner revoking it."""
    with session_scope(api.services.factory) as s:
        security.find_user(s, "tester").max_writes_per_minute = 2
    leaked = _mint(api, api.auth, name="leaked")  # write 1
    _mint(api, _bearer(leaked["token"]), name="spent")  # write 2: the budget is spent
    over = api.client.post("/api/v1/tokens", json={}, headers=_bearer(leaked["token"]))
    assert over.status_code == 429, over.text
    for _ in range(3):  # revoking, again and again, is never refused for the rate
        resp = api.client.delete(f"/api/v1/tokens/{leaked['id']}", headers=api.auth)
        assert resp.status_code == 200, resp.text
    assert _me(api, leaked["token"]) == 401


@pytest.mark.parametrize("name", ["a\x1b[2Jb", "bell\x07", "right-to-left \u202e", "new\nline", "nul\x00"])
def test_a_token_name_with_a_control_character_is_a_422_naming_it(api: Api, name: str):
    resp = api.client.post("/api/v1/tokens", json={"name": name}, headers=api.auth)
    assert resp.status_code == 422, resp.text
    assert resp.json()["detail"][0]["field"] == "name" and "control characters" in resp.text
    with session_scope(api.services.factory) as s, pytest.raises(ValueError, match="control characters"):
        security.create_token(s, api.services.secret_key, security.find_user(s, "tester"), name)


def test_tokens_list_escapes_what_it_prints(settings, monkeypatch, capsys):
    """A name stored before names were checked prints escaped: the terminal sees no escape sequence."""
    from engine.cli import main

    for key, value in {"DATA_DIR": settings.data_dir, "TOKEN_SECRET": "test-secret"}.items():
        monkeypatch.setenv(f"NERFSLAM_{key}", str(value))
    with session_scope(Api(settings).services.factory) as s:
        s.get_one(models.ApiToken, 1).name = "evil\x1b]0;owned\x07\u202e"
    assert main(["tokens", "list"]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\x07" not in out and "\u202e" not in out
    assert "evil\\x1b]0;owned\\x07\\u202e" in out


def test_user_names_ignore_case(api: Api):
    resp = api.client.post("/api/v1/users", json={"name": "Tester"}, headers=api.admin)
    assert resp.status_code == 409 and "'tester' exists already" in resp.text, resp.text
    minted = _mint(api, api.admin, user="TESTER", name="for tester")
    assert minted["user"] == "tester"
    with session_scope(api.services.factory) as s:
        assert security.find_user(s, "TeStEr").name == "tester"
