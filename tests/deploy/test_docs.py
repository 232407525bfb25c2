"""docs/deploy.md names only settings and compose variables that exist, and the services compose defines."""

from __future__ import annotations

import re

import yaml

from server.settings import Settings
from tests.support.dockerfile import ROOT

DOC = (ROOT / "docs" / "deploy.md").read_text()
COMPOSE_TEXT = (ROOT / "docker-compose.yml").read_text()


def test_every_variable_the_page_names_is_a_setting_or_a_compose_variable():
    settings = {f"NERFSLAM_{name.upper()}" for name in Settings.model_fields}
    compose_vars = set(re.findall(r"\$\{(\w+)", COMPOSE_TEXT))
    named = set(re.findall(r"\bNERFSLAM_[A-Z_]+[A-Z]\b", DOC))
    assert named, "the page names no setting"
    unknown = sorted(named - settings - compose_vars)
    assert not unknown, f"docs/deploy.md names variables nothing reads: {unknown}"


def test_the_services_and_profiles_the_page_names_exist():
    services = yaml.safe_load(COMPOSE_TEXT)["services"]
    for name in re.findall(r"`(worker(?:-gpu\d)?|postgres|redis|migrate|api)`", DOC):
        assert name in services, name
    profiles = {p for s in services.values() for p in s.get("profiles", [])}
    assert {"gpu", *(f"gpu{i}" for i in range(8))} <= profiles
